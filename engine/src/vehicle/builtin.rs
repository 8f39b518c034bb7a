//! Vehicles compiled into the binary, addressed as `builtin:NAME`.

use super::{parse_vehicle, Vehicle};
use crate::input::InputError;

/// The Space Shuttle early-entry vehicle file, as shipped.
pub const BUILTIN_SHUTTLE_ENTRY: &str = include_str!("../../vehicles/shuttle-entry.toml");

const BUILTINS: &[(&str, &str)] = &[("shuttle-entry", BUILTIN_SHUTTLE_ENTRY)];

/// Names accepted after `builtin:`.
pub fn builtin_names() -> impl Iterator<Item = &'static str> {
    BUILTINS.iter().map(|(n, _)| *n)
}

/// The text and parsed vehicle of a built-in, or an error naming the known ones.
pub fn builtin(name: &str) -> Result<(&'static str, Vehicle), InputError> {
    let text = builtin_text(name)?;
    Ok((text, parse_vehicle(&format!("builtin:{name}"), text)?))
}

/// The text of a built-in vehicle file, or an error naming the known ones.
pub fn builtin_text(name: &str) -> Result<&'static str, InputError> {
    let Some((_, text)) = BUILTINS.iter().find(|(n, _)| *n == name) else {
        return Err(InputError {
            file: format!("builtin:{name}"),
            line: 0,
            key: String::new(),
            message: format!(
                "no built-in vehicle of that name; known: {}",
                builtin_names()
                    .map(|n| format!("builtin:{n}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        });
    };
    Ok(text)
}
