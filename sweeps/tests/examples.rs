mod common;

use std::path::Path;

use common::shuttle;
use disperse_sweeps::{SamplerKind, Spec};

fn examples() -> Vec<(String, Spec)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/sweeps");
    let mut out = Vec::new();
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            let text = std::fs::read_to_string(&p).unwrap();
            let spec = Spec::parse(&name, &text).unwrap_or_else(|e| panic!("{e}"));
            out.push((name, spec));
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

#[test]
fn example_specs_parse_and_resolve() {
    let all = examples();
    let names: Vec<&str> = all.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "entry-lhs.toml",
            "monte-carlo.toml",
            "sampled-delays.toml",
            "small-grid.toml"
        ]
    );
    let v = shuttle();
    for (name, spec) in &all {
        assert_eq!(spec.vehicle, "builtin:shuttle-entry", "{name}");
        let plan = spec.resolve(&v).unwrap_or_else(|e| panic!("{e}"));
        for k in [0, plan.cases() / 2, plan.cases() - 1] {
            let values = plan.values(k);
            assert_eq!(values.len(), spec.params.len());
            assert!(values.iter().all(|x| x.is_finite()), "{name} case {k}");
            plan.vehicle(k);
        }
    }
    let by = |n: &str| &all.iter().find(|(m, _)| m == n).unwrap().1;
    assert_eq!(by("small-grid.toml").sampler, SamplerKind::Grid);
    assert_eq!(by("small-grid.toml").cases, 18);
    assert_eq!(by("entry-lhs.toml").sampler, SamplerKind::Lhs);
    assert_eq!(by("entry-lhs.toml").cases, 20_000);
    assert_eq!(by("monte-carlo.toml").sampler, SamplerKind::MonteCarlo);
    let z = by("sampled-delays.toml");
    assert_eq!(z.analysis.domain, disperse_sweeps::spec::TimeDomain::Z);
    assert_eq!(z.cases, 3 * 4 * 3 * 3);
}
