//! Reading TOML input files with every error located at file, line and key.
//!
//! Vehicle files (and, later, sweep specs and gate thresholds) are read through [`Doc`] and
//! [`Tbl`]: typed getters that know the dotted path of what they read, so a wrong type, a
//! non-finite number or an unknown key is reported as `file:line: path: what was expected`.
//! Each table must be [`Tbl::finish`]ed, which rejects keys nobody read (with a "did you mean").
//!
//! A scalar may carry its provenance next to it: `key = { value = 1.0, source = "seed L561" }`
//! or `key = { value = 1.0, assumed = "why" }`. Plain `key = 1.0` is accepted too; the
//! provenance of every annotated value is collected in [`Doc::provenance`].

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::fmt;
use std::ops::Range;

use toml_edit::{Item, TableLike, Value};

/// A bad input: where it is and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct InputError {
    /// File name as given by the user (or `builtin:NAME`).
    pub file: String,
    /// 1-based line number; 0 when the problem is not tied to a line.
    pub line: usize,
    /// Dotted key path, e.g. `mass.ixx_slug_ft2` or `surface[2].trim_deg`.
    pub key: String,
    /// What is wrong and what was expected.
    pub message: String,
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.line, self.key.is_empty()) {
            (0, true) => write!(f, "{}: {}", self.file, self.message),
            (0, false) => write!(f, "{}: {}: {}", self.file, self.key, self.message),
            (l, true) => write!(f, "{}:{}: {}", self.file, l, self.message),
            (l, false) => write!(f, "{}:{}: {}: {}", self.file, l, self.key, self.message),
        }
    }
}

/// Where a value came from, as annotated in the file.
#[derive(Debug, Clone, PartialEq)]
pub enum Provenance {
    /// Taken from a source (`source = "seed L561"`).
    Source(String),
    /// Filled in where the source is silent (`assumed = "reason"`).
    Assumed(String),
}

/// A parsed TOML document plus the text needed to turn byte offsets into line numbers.
pub struct Doc {
    file: String,
    line_starts: Vec<usize>,
    doc: toml_edit::Document<String>,
    provenance: RefCell<Vec<(String, Provenance)>>,
}

impl Doc {
    /// Parses `text`; a syntax error is reported at its line.
    pub fn parse(file: &str, text: &str) -> Result<Doc, InputError> {
        let line_starts = std::iter::once(0)
            .chain(text.match_indices('\n').map(|(i, _)| i + 1))
            .collect::<Vec<_>>();
        let line_of = |off: usize| line_starts.partition_point(|&s| s <= off);
        let doc = toml_edit::Document::parse(text.to_owned()).map_err(|e| {
            let line = e.span().map(|s| line_of(s.start)).unwrap_or(0);
            InputError {
                file: file.to_owned(),
                line,
                key: String::new(),
                message: format!(
                    "TOML syntax error: {}",
                    e.message().trim().replace('\n', " ")
                ),
            }
        })?;
        Ok(Doc {
            file: file.to_owned(),
            line_starts,
            doc,
            provenance: RefCell::new(Vec::new()),
        })
    }

    /// The top-level table.
    pub fn root(&self) -> Tbl<'_> {
        Tbl {
            doc: self,
            path: String::new(),
            t: self.doc.as_table(),
            span: None,
            used: RefCell::default(),
        }
    }

    /// Every value annotated with `source` or `assumed`, by key path, in reading order.
    pub fn provenance(&self) -> Vec<(String, Provenance)> {
        self.provenance.borrow().clone()
    }

    /// The file name errors are reported against.
    pub fn file(&self) -> &str {
        &self.file
    }

    fn line(&self, span: Option<Range<usize>>) -> usize {
        span.map(|s| self.line_starts.partition_point(|&st| st <= s.start))
            .unwrap_or(0)
    }

    /// An error not tied to one key's line (but to a key path).
    pub fn error_at(&self, line: usize, key: &str, message: impl Into<String>) -> InputError {
        InputError {
            file: self.file.clone(),
            line,
            key: key.to_owned(),
            message: message.into(),
        }
    }
}

/// One table of a [`Doc`], with the keys read so far.
pub struct Tbl<'d> {
    doc: &'d Doc,
    path: String,
    t: &'d dyn TableLike,
    span: Option<Range<usize>>,
    used: RefCell<BTreeSet<String>>,
}

/// The type a value was expected to have, for messages.
fn type_name(item: &Item) -> &'static str {
    match item {
        Item::None => "nothing",
        Item::Table(_) | Item::Value(Value::InlineTable(_)) => "a table",
        Item::ArrayOfTables(_) => "an array of tables",
        Item::Value(Value::String(_)) => "a string",
        Item::Value(Value::Integer(_)) => "an integer",
        Item::Value(Value::Float(_)) => "a number",
        Item::Value(Value::Boolean(_)) => "a boolean",
        Item::Value(Value::Datetime(_)) => "a date-time",
        Item::Value(Value::Array(_)) => "an array",
    }
}

fn item_span(item: &Item) -> Option<Range<usize>> {
    match item {
        Item::Value(v) => v.span(),
        Item::Table(t) => t.span(),
        Item::ArrayOfTables(a) => a.span(),
        Item::None => None,
    }
}

/// Edit distance, for "did you mean" suggestions.
fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != cb))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The closest of `candidates` to `key`, if it is close enough to be a likely typo.
pub fn suggest<'a>(key: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    candidates
        .into_iter()
        .map(|c| (levenshtein(key, c), c))
        .filter(|&(d, c)| d <= 2.max(c.len() / 3))
        .min_by_key(|&(d, _)| d)
        .map(|(_, c)| c)
}

impl<'d> Tbl<'d> {
    /// Dotted path of `key` inside this table.
    pub fn path_of(&self, key: &str) -> String {
        if self.path.is_empty() {
            key.to_owned()
        } else {
            format!("{}.{}", self.path, key)
        }
    }

    /// This table's own path.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// Line of `key` (its value, or the table header when the key is absent).
    pub fn line_of(&self, key: &str) -> usize {
        match self.t.get(key) {
            Some(item) => self.doc.line(
                self.t
                    .key(key)
                    .and_then(|k| k.span())
                    .or_else(|| item_span(item)),
            ),
            None => self.doc.line(self.span.clone()),
        }
    }

    /// An error about `key` of this table, at its line.
    pub fn error(&self, key: &str, message: impl Into<String>) -> InputError {
        self.doc
            .error_at(self.line_of(key), &self.path_of(key), message)
    }

    /// An error about this table as a whole, at its header.
    pub fn table_error(&self, message: impl Into<String>) -> InputError {
        self.doc
            .error_at(self.doc.line(self.span.clone()), &self.path, message)
    }

    fn get(&self, key: &str) -> Option<&'d Item> {
        self.used.borrow_mut().insert(key.to_owned());
        self.t.get(key).filter(|i| !i.is_none())
    }

    /// Whether `key` is present (marks it as read).
    pub fn has(&self, key: &str) -> bool {
        self.get(key).is_some()
    }

    fn missing(&self, key: &str, expected: &str) -> InputError {
        // A key that is present but misspelt is the likeliest cause: name it.
        let hint = {
            let used = self.used.borrow();
            let unread: Vec<&str> = self
                .t
                .iter()
                .map(|(k, _)| k)
                .filter(|k| *k != key && !used.contains(*k))
                .collect();
            unread
                .into_iter()
                .map(|k| (k, suggest(key, [k])))
                .find(|(_, s)| s.is_some())
                .map(|(k, _)| format!(" (is `{k}` on line {} a misspelling?)", self.line_of(k)))
                .unwrap_or_default()
        };
        self.doc.error_at(
            self.doc.line(self.span.clone()),
            &self.path_of(key),
            format!("missing key; expected {expected}{hint}"),
        )
    }

    fn wrong(&self, key: &str, item: &Item, expected: &str) -> InputError {
        self.error(
            key,
            format!("expected {expected}, found {}", type_name(item)),
        )
    }

    /// Unwraps `{ value = …, source|assumed = "…" }`, recording the provenance.
    fn annotated(&self, key: &str, item: &'d Item) -> Result<&'d Item, InputError> {
        let Some(t) = item.as_table_like() else {
            return Ok(item);
        };
        if t.get("value").is_none() {
            return Ok(item);
        }
        let mut value = None;
        let mut prov = None;
        for (k, v) in t.iter() {
            match k {
                "value" => value = Some(v),
                "source" | "assumed" => {
                    let text = v.as_str().ok_or_else(|| {
                        self.error(
                            key,
                            format!("`{k}` must be a string describing where the value comes from"),
                        )
                    })?;
                    if prov.is_some() {
                        return Err(self.error(key, "give either `source` or `assumed`, not both"));
                    }
                    prov = Some(if k == "source" {
                        Provenance::Source(text.to_owned())
                    } else {
                        Provenance::Assumed(text.to_owned())
                    });
                }
                other => {
                    let hint = suggest(other, ["value", "source", "assumed"])
                        .map(|s| format!(" (did you mean `{s}`?)"))
                        .unwrap_or_default();
                    return Err(self.error(
                        key,
                        format!("unknown key `{other}` in an annotated value; expected value, source or assumed{hint}"),
                    ));
                }
            }
        }
        if let Some(p) = prov {
            self.doc
                .provenance
                .borrow_mut()
                .push((self.path_of(key), p));
        }
        Ok(value.expect("checked above"))
    }

    fn number(&self, key: &str, item: &Item) -> Result<f64, InputError> {
        let x = match item {
            Item::Value(Value::Float(f)) => *f.value(),
            Item::Value(Value::Integer(i)) => *i.value() as f64,
            other => return Err(self.wrong(key, other, "a number")),
        };
        if !x.is_finite() {
            return Err(self.error(key, format!("expected a finite number, found {x}")));
        }
        Ok(x)
    }

    /// A required finite number (integers accepted).
    pub fn f64(&self, key: &str) -> Result<f64, InputError> {
        self.opt_f64(key)?
            .ok_or_else(|| self.missing(key, "a number"))
    }

    /// An optional finite number.
    pub fn opt_f64(&self, key: &str) -> Result<Option<f64>, InputError> {
        match self.get(key) {
            None => Ok(None),
            Some(item) => {
                let item = self.annotated(key, item)?;
                self.number(key, item).map(Some)
            }
        }
    }

    /// A number with a default when absent.
    pub fn f64_or(&self, key: &str, default: f64) -> Result<f64, InputError> {
        Ok(self.opt_f64(key)?.unwrap_or(default))
    }

    /// A required number that must satisfy `ok`, else `expected` is reported.
    pub fn f64_where(
        &self,
        key: &str,
        expected: &str,
        ok: impl Fn(f64) -> bool,
    ) -> Result<f64, InputError> {
        let x = self.f64(key)?;
        if ok(x) {
            Ok(x)
        } else {
            Err(self.error(key, format!("expected {expected}, found {x}")))
        }
    }

    /// An optional number with a default that must satisfy `ok`.
    pub fn f64_or_where(
        &self,
        key: &str,
        default: f64,
        expected: &str,
        ok: impl Fn(f64) -> bool,
    ) -> Result<f64, InputError> {
        let x = self.f64_or(key, default)?;
        if ok(x) {
            Ok(x)
        } else {
            Err(self.error(key, format!("expected {expected}, found {x}")))
        }
    }

    /// A non-negative integer with a default.
    pub fn usize_or(&self, key: &str, default: usize) -> Result<usize, InputError> {
        match self.get(key) {
            None => Ok(default),
            Some(item) => match self.annotated(key, item)? {
                Item::Value(Value::Integer(i)) if *i.value() >= 0 => Ok(*i.value() as usize),
                Item::Value(Value::Integer(i)) => Err(self.error(
                    key,
                    format!("expected a non-negative integer, found {}", i.value()),
                )),
                other => Err(self.wrong(key, other, "a non-negative integer")),
            },
        }
    }

    /// A required string.
    pub fn str(&self, key: &str) -> Result<&'d str, InputError> {
        self.opt_str(key)?
            .ok_or_else(|| self.missing(key, "a string"))
    }

    /// An optional string.
    pub fn opt_str(&self, key: &str) -> Result<Option<&'d str>, InputError> {
        match self.get(key) {
            None => Ok(None),
            Some(item) => item
                .as_str()
                .map(Some)
                .ok_or_else(|| self.wrong(key, item, "a string")),
        }
    }

    /// An optional list of strings; a single string is a list of one.
    pub fn opt_str_list(&self, key: &str) -> Result<Option<Vec<&'d str>>, InputError> {
        let Some(item) = self.get(key) else {
            return Ok(None);
        };
        if let Some(s) = item.as_str() {
            return Ok(Some(vec![s]));
        }
        let Some(arr) = item.as_array() else {
            return Err(self.wrong(key, item, "a string or an array of strings"));
        };
        arr.iter()
            .map(|v| {
                v.as_str().ok_or_else(|| {
                    self.error(
                        key,
                        "expected an array of strings, found an element that is not a string",
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Some)
    }

    /// A string that must be one of `choices`, with a default.
    pub fn choice_or(
        &self,
        key: &str,
        choices: &[&'static str],
        default: &'static str,
    ) -> Result<&'static str, InputError> {
        let Some(s) = self.opt_str(key)? else {
            return Ok(default);
        };
        choices.iter().copied().find(|c| *c == s).ok_or_else(|| {
            let hint = suggest(s, choices.iter().copied())
                .map(|c| format!(" (did you mean `{c}`?)"))
                .unwrap_or_default();
            self.error(
                key,
                format!("expected one of {}, found `{s}`{hint}", choices.join(", ")),
            )
        })
    }

    /// An optional boolean with a default.
    pub fn bool_or(&self, key: &str, default: bool) -> Result<bool, InputError> {
        match self.get(key) {
            None => Ok(default),
            Some(item) => item
                .as_bool()
                .ok_or_else(|| self.wrong(key, item, "true or false")),
        }
    }

    /// A required array of finite numbers of length `n` (any length when `n` is `None`).
    pub fn f64_array(&self, key: &str, n: Option<usize>) -> Result<Vec<f64>, InputError> {
        self.opt_f64_array(key, n)?.ok_or_else(|| {
            self.missing(
                key,
                &n.map_or("an array of numbers".into(), |n| {
                    format!("an array of {n} numbers")
                }),
            )
        })
    }

    /// An optional array of finite numbers.
    pub fn opt_f64_array(
        &self,
        key: &str,
        n: Option<usize>,
    ) -> Result<Option<Vec<f64>>, InputError> {
        let Some(item) = self.get(key) else {
            return Ok(None);
        };
        let item = self.annotated(key, item)?;
        let expected = n.map_or("an array of numbers".into(), |n| {
            format!("an array of {n} numbers")
        });
        let Some(arr) = item.as_array() else {
            return Err(self.wrong(key, item, &expected));
        };
        let mut out = Vec::with_capacity(arr.len());
        for v in arr.iter() {
            let x = match v {
                Value::Float(f) => *f.value(),
                Value::Integer(i) => *i.value() as f64,
                other => {
                    return Err(self.error(
                        key,
                        format!(
                            "expected {expected}, found an element that is {}",
                            type_name(&Item::Value(other.clone()))
                        ),
                    ))
                }
            };
            if !x.is_finite() {
                return Err(self.error(key, format!("expected finite numbers, found {x}")));
            }
            out.push(x);
        }
        if let Some(n) = n {
            if out.len() != n {
                return Err(self.error(key, format!("expected {expected}, found {}", out.len())));
            }
        }
        Ok(Some(out))
    }

    /// A required `[x, y, z]` triple.
    pub fn vec3(&self, key: &str) -> Result<[f64; 3], InputError> {
        let v = self.f64_array(key, Some(3))?;
        Ok([v[0], v[1], v[2]])
    }

    /// A required sub-table.
    pub fn table(&self, key: &str) -> Result<Tbl<'d>, InputError> {
        self.opt_table(key)?
            .ok_or_else(|| self.missing(key, "a table"))
    }

    /// An optional sub-table (`[a.b]` or an inline `{ … }`).
    pub fn opt_table(&self, key: &str) -> Result<Option<Tbl<'d>>, InputError> {
        let Some(item) = self.get(key) else {
            return Ok(None);
        };
        let t = item
            .as_table_like()
            .ok_or_else(|| self.wrong(key, item, "a table"))?;
        let span = item_span(item).or_else(|| self.t.key(key).and_then(|k| k.span()));
        Ok(Some(Tbl {
            doc: self.doc,
            path: self.path_of(key),
            t,
            span,
            used: RefCell::default(),
        }))
    }

    /// Keys of this table in file order (for tables keyed by name, e.g. mode shapes by node).
    pub fn keys(&self) -> Vec<&'d str> {
        self.t.iter().map(|(k, _)| k).collect()
    }

    /// An array of tables (`[[key]]` or `key = [{…}, …]`); absent means empty.
    pub fn tables(&self, key: &str) -> Result<Vec<Tbl<'d>>, InputError> {
        let Some(item) = self.get(key) else {
            return Ok(Vec::new());
        };
        let base = self.path_of(key);
        let mk = |i: usize, t: &'d dyn TableLike, span| Tbl {
            doc: self.doc,
            path: format!("{base}[{}]", i + 1),
            t,
            span,
            used: RefCell::default(),
        };
        match item {
            Item::ArrayOfTables(a) => Ok(a
                .iter()
                .enumerate()
                .map(|(i, t)| mk(i, t as &dyn TableLike, t.span()))
                .collect()),
            Item::Value(Value::Array(a)) => a
                .iter()
                .enumerate()
                .map(|(i, v)| match v {
                    Value::InlineTable(t) => Ok(mk(i, t as &dyn TableLike, t.span())),
                    _ => Err(self.error(key, "expected an array of tables")),
                })
                .collect(),
            other => Err(self.wrong(key, other, "an array of tables ([[…]])")),
        }
    }

    /// Rejects every key that was not read, suggesting the nearest known one.
    pub fn finish(&self, known_extra: &[&str]) -> Result<(), InputError> {
        let used = self.used.borrow();
        for (k, _) in self.t.iter() {
            if used.contains(k) || known_extra.contains(&k) {
                continue;
            }
            let hint = suggest(
                k,
                used.iter()
                    .map(String::as_str)
                    .chain(known_extra.iter().copied()),
            )
            .map(|s| format!(" (did you mean `{s}`?)"))
            .unwrap_or_default();
            return Err(self.error(k, format!("unknown key{hint}")));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_carry_line_and_path() {
        let doc = Doc::parse("v.toml", "a = 1\n[mass]\nm = \"x\"\nk = nan\n").unwrap();
        let root = doc.root();
        assert_eq!(root.f64("a").unwrap(), 1.0);
        let mass = root.table("mass").unwrap();
        let e = mass.f64("m").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (3, "mass.m"));
        assert!(
            e.message.contains("expected a number, found a string"),
            "{e}"
        );
        let e = mass.f64("k").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (4, "mass.k"));
        let e = mass.f64("absent").unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (2, "mass.absent"));
    }

    #[test]
    fn annotated_values_record_provenance() {
        let doc = Doc::parse(
            "v.toml",
            "x = { value = 2.5, assumed = \"symmetry\" }\ny = { value = 1, source = \"L1\" }\n",
        )
        .unwrap();
        let root = doc.root();
        assert_eq!(root.f64("x").unwrap(), 2.5);
        assert_eq!(root.f64("y").unwrap(), 1.0);
        root.finish(&[]).unwrap();
        let p = doc.provenance();
        assert_eq!(p[0], ("x".into(), Provenance::Assumed("symmetry".into())));
        assert_eq!(p[1], ("y".into(), Provenance::Source("L1".into())));
    }

    #[test]
    fn unknown_keys_get_a_suggestion() {
        let doc = Doc::parse("v.toml", "[mass]\nmass_slug = 1\nixx_slugft2 = 3\n").unwrap();
        let mass = doc.root().table("mass").unwrap();
        mass.f64("mass_slug").unwrap();
        mass.opt_f64("ixx_slug_ft2").unwrap();
        let e = mass.finish(&[]).unwrap_err();
        assert_eq!(e.line, 3);
        assert!(e.message.contains("did you mean `ixx_slug_ft2`"), "{e}");
    }

    #[test]
    fn syntax_errors_have_a_line() {
        let e = Doc::parse("v.toml", "a = 1\nb = = 2\n").err().unwrap();
        assert_eq!(e.line, 2);
        assert!(e.message.starts_with("TOML syntax error"));
    }
}
