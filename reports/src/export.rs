//! State-space exports that any other tool can load: JSON (`{"a": [[…]], …}`) and NumPy
//! `.npz` (arrays `a`, `b`, `c`, `d`, `output_delay_s` as float64 and `states`, `inputs`,
//! `outputs` as unicode string arrays; `np.load(f)` reads it without pickling).

use std::io::{self, Write};

use disperse_engine::ss::StateSpace;
use faer::MatRef;
use serde_json::{json, Value};

fn mat(m: MatRef<'_, f64>) -> Value {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>())
        .collect::<Vec<_>>()
        .into()
}

/// The system as a JSON object; `extra` fields (e.g. `dt_s`, a sign convention) are merged in.
pub fn state_space_json(ss: &StateSpace, extra: Value) -> Value {
    let mut v = json!({
        "a": mat(ss.a.as_ref()),
        "b": mat(ss.b.as_ref()),
        "c": mat(ss.c.as_ref()),
        "d": mat(ss.d.as_ref()),
        "states": ss.states.as_slice(),
        "inputs": ss.inputs.as_slice(),
        "outputs": ss.outputs.as_slice(),
        "output_delay_s": ss.output_delay_s,
    });
    if let (Some(o), Value::Object(e)) = (v.as_object_mut(), extra) {
        o.extend(e);
    }
    v
}

/// One `.npy` file (format 1.0) holding a C-order array.
fn npy(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let shape_s = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // magic(6) + version(2) + len(2) + header + '\n' must be a multiple of 64.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

fn f64_npy(shape: &[usize], values: impl Iterator<Item = f64>) -> Vec<u8> {
    let data: Vec<u8> = values.flat_map(f64::to_le_bytes).collect();
    npy("<f8", shape, &data)
}

fn str_npy(names: &[String]) -> Vec<u8> {
    let width = names
        .iter()
        .map(|s| s.chars().count())
        .max()
        .unwrap_or(1)
        .max(1);
    let mut data = Vec::with_capacity(names.len() * width * 4);
    for s in names {
        let mut n = 0;
        for ch in s.chars() {
            data.extend_from_slice(&(ch as u32).to_le_bytes());
            n += 1;
        }
        data.extend(std::iter::repeat_n(0u8, (width - n) * 4));
    }
    npy(&format!("<U{width}"), &[names.len()], &data)
}

fn mat_npy(m: MatRef<'_, f64>) -> Vec<u8> {
    f64_npy(
        &[m.nrows(), m.ncols()],
        (0..m.nrows()).flat_map(move |i| (0..m.ncols()).map(move |j| m[(i, j)])),
    )
}

/// Writes the system as an uncompressed `.npz` (a zip of `.npy` members), with optional
/// scalar float members (`dt_s`, …).
pub fn write_npz(ss: &StateSpace, scalars: &[(&str, f64)], out: &mut impl Write) -> io::Result<()> {
    let mut members: Vec<(String, Vec<u8>)> = vec![
        ("a.npy".into(), mat_npy(ss.a.as_ref())),
        ("b.npy".into(), mat_npy(ss.b.as_ref())),
        ("c.npy".into(), mat_npy(ss.c.as_ref())),
        ("d.npy".into(), mat_npy(ss.d.as_ref())),
        (
            "output_delay_s.npy".into(),
            f64_npy(
                &[ss.output_delay_s.len()],
                ss.output_delay_s.iter().copied(),
            ),
        ),
        ("states.npy".into(), str_npy(&ss.states)),
        ("inputs.npy".into(), str_npy(&ss.inputs)),
        ("outputs.npy".into(), str_npy(&ss.outputs)),
    ];
    for (name, x) in scalars {
        members.push((format!("{name}.npy"), f64_npy(&[], std::iter::once(*x))));
    }
    write_stored_zip(&members, out)
}

/// A zip archive with stored (uncompressed) members: local headers, data, central directory.
fn write_stored_zip(members: &[(String, Vec<u8>)], out: &mut impl Write) -> io::Result<()> {
    let mut central = Vec::new();
    let mut offset: u32 = 0;
    for (name, data) in members {
        let crc = crc32fast::hash(data);
        let size =
            u32::try_from(data.len()).map_err(|_| io::Error::other("npz member over 4 GiB"))?;
        let mut local = Vec::new();
        local.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        local.extend_from_slice(&20u16.to_le_bytes()); // version needed
        local.extend_from_slice(&0u16.to_le_bytes()); // flags
        local.extend_from_slice(&0u16.to_le_bytes()); // stored
        local.extend_from_slice(&0u16.to_le_bytes()); // time
        local.extend_from_slice(&0x21u16.to_le_bytes()); // date 1980-01-01
        local.extend_from_slice(&crc.to_le_bytes());
        local.extend_from_slice(&size.to_le_bytes());
        local.extend_from_slice(&size.to_le_bytes());
        local.extend_from_slice(&(name.len() as u16).to_le_bytes());
        local.extend_from_slice(&0u16.to_le_bytes());
        local.extend_from_slice(name.as_bytes());
        out.write_all(&local)?;
        out.write_all(data)?;
        central.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        central.extend_from_slice(&20u16.to_le_bytes()); // made by
        central.extend_from_slice(&local[4..30]); // version needed … extra len
        central.extend_from_slice(&0u16.to_le_bytes()); // comment len
        central.extend_from_slice(&0u16.to_le_bytes()); // disk
        central.extend_from_slice(&0u16.to_le_bytes()); // internal attrs
        central.extend_from_slice(&0u32.to_le_bytes()); // external attrs
        central.extend_from_slice(&offset.to_le_bytes());
        central.extend_from_slice(name.as_bytes());
        offset += local.len() as u32 + size;
    }
    out.write_all(&central)?;
    let mut end = Vec::new();
    end.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    end.extend_from_slice(&0u16.to_le_bytes());
    end.extend_from_slice(&0u16.to_le_bytes());
    end.extend_from_slice(&(members.len() as u16).to_le_bytes());
    end.extend_from_slice(&(members.len() as u16).to_le_bytes());
    end.extend_from_slice(&(central.len() as u32).to_le_bytes());
    end.extend_from_slice(&offset.to_le_bytes());
    end.extend_from_slice(&0u16.to_le_bytes());
    out.write_all(&end)
}
