//! Builds and encodes the five Parquet parts of one batch of 256 rigid cases of the built-in
//! dispersions, N times (`encode_parts [N]`): the writer's encoding work without the files,
//! for profiling (`valgrind --tool=callgrind`, the difference of two N).
use disperse_reports::results::{BatchParts, CaseRecord};
use disperse_sweeps::runner::{DEFAULT_SPEC, DEFAULT_SPEC_NAME};
use disperse_sweeps::{Model, Spec, Sweep};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let mut spec = Spec::parse(DEFAULT_SPEC_NAME, DEFAULT_SPEC).unwrap();
    spec.cases = 256;
    spec.analysis.model = Model::Rigid;
    spec.analysis.describing_function = false;
    spec.params
        .retain(|p| disperse_sweeps::params::rigid_ignores(p.path.as_str()).is_none());
    let sweep = Sweep::from_spec(DEFAULT_SPEC_NAME, DEFAULT_SPEC, spec).unwrap();
    let d = disperse_engine::control::design(sweep.plan.base_vehicle()).unwrap();
    let records: Vec<CaseRecord> = (0..256).map(|k| sweep.record_without_df(&d, k)).collect();
    let params = sweep.param_names();
    let t = std::time::Instant::now();
    let mut bytes = 0;
    for _ in 0..n {
        let mut parts = BatchParts::new(&params, "s").unwrap();
        parts.append(&records).unwrap();
        bytes += parts
            .finish()
            .unwrap()
            .iter()
            .map(|p| p.1.len())
            .sum::<usize>();
    }
    let per_case = t.elapsed().as_secs_f64() / (n.max(1) * 256) as f64;
    println!(
        "{} bytes a case, {:.1} µs a case",
        bytes / n.max(1) / 256,
        per_case * 1e6
    );
}
