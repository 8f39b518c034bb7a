//! The exported plant's frequency response equals python-control's for the same matrices,
//! for both export formats and both delay forms (Padé states, exact output delays).

mod common;
use common::*;
use disperse_engine::plant::{build_plant, DelayModel, PlantOptions};
use disperse_engine::vehicle::builtin;
use serde_json::json;

/// Relative Frobenius error per frequency must stay below 1e-9: both sides solve
/// (jωI − A)x = B in double precision with a condition number ≲ 1e5 at these frequencies, so
/// agreement to ~1e-11 is expected; 1e-9 leaves margin without hiding a modelling difference
/// (a wrong sign or a dropped term changes the response at the 1e-3 level or more).
#[test]
fn plant_frequency_response_matches_python_control() {
    let (_, v) = builtin("shuttle-entry").unwrap();
    let dir = scratch("plant_oracle");
    let w = [1e-3, 0.05, 0.3, 1.0, 3.0, 9.0, 9.3, 20.0, 60.0, 150.0];
    for (delays, what) in [("pade", "plant"), ("exact", "plant"), ("pade", "rigid")] {
        let npz = dir.join(format!("{what}-{delays}.npz"));
        let js = dir.join(format!("{what}-{delays}.json"));
        for (fmt, out) in [("npz", &npz), ("json", &js)] {
            let o = disperse(&[
                "export",
                "--what",
                what,
                "--delays",
                delays,
                "--format",
                fmt,
                "--out",
                path_str(out),
            ]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
        let r = run_oracle("freqresp.py", &json!({"npz": npz, "json": js, "w": w}));
        assert_eq!(r["npz_equals_json"], true, "npz and json exports differ");
        let mut opts = if what == "rigid" {
            PlantOptions::rigid(v.options.rate_axes, v.options.turn_coordination)
        } else {
            PlantOptions::from_vehicle(&v)
        };
        opts.delays = if delays == "exact" {
            DelayModel::Exact
        } else {
            DelayModel::Pade
        };
        let p = build_plant(&v, &opts).unwrap();
        for (k, &wk) in w.iter().enumerate() {
            let g = p.ss.freq_response(wk);
            let (mut num, mut den) = (0.0f64, 0.0f64);
            for i in 0..g.nrows() {
                for j in 0..g.ncols() {
                    let re = r["re"][k][i][j].as_f64().unwrap();
                    let im = r["im"][k][i][j].as_f64().unwrap();
                    num += (g[(i, j)].re - re).powi(2) + (g[(i, j)].im - im).powi(2);
                    den += re * re + im * im;
                }
            }
            let rel = (num / den).sqrt();
            assert!(
                rel < 1e-9,
                "{what}/{delays} at {wk} rad/s: relative error {rel:e}"
            );
        }
    }
}
