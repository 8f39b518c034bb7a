//! A gate's outcome as a terminal table, Markdown and JUnit XML.

use std::fmt::Write;

use super::{Bound, GateOutcome, Rule, RuleOutcome, Statistic, Thresholds};

/// A number for a table: `inf`, integers without decimals, otherwise 4 significant digits.
pub fn number(x: f64) -> String {
    if x.is_infinite() {
        return if x > 0.0 {
            "+inf".into()
        } else {
            "-inf".into()
        };
    }
    if x.is_nan() {
        return "-".into();
    }
    if x == x.trunc() && x.abs() < 1e9 {
        return format!("{x:.0}");
    }
    let digits = 4 - 1 - x.abs().log10().floor() as i32;
    if (0..=8).contains(&digits) {
        format!("{x:.*}", digits as usize)
    } else {
        format!("{x:.3e}")
    }
}

/// The bound in words: `≥ 6 dB`, `= false`.
pub fn bound_text(rule: &Rule) -> String {
    let unit = if rule.metric.unit.is_empty() {
        String::new()
    } else {
        format!(" {}", rule.metric.unit)
    };
    let name = if rule.metric.magnitude {
        format!("|{}|", rule.metric.name)
    } else {
        rule.metric.name.to_owned()
    };
    match rule.bound {
        Bound::Min(b) => format!("{name} ≥ {}{unit}", number(b)),
        Bound::Max(b) => format!("{name} ≤ {}{unit}", number(b)),
        Bound::Expect(e) => format!("{name} = {e}"),
    }
}

/// The statistic in words.
pub fn statistic_text(rule: &Rule) -> String {
    match rule.statistic {
        Statistic::All => "every case".into(),
        Statistic::Percentile(p) => format!("percentile {}", number(p)),
        Statistic::Fraction(f) => format!("≥ {} % of cases", number(100.0 * f)),
        Statistic::Confidence {
            fraction,
            confidence,
        } => format!(
            "{} % of cases at {} % confidence",
            number(100.0 * fraction),
            number(100.0 * confidence)
        ),
    }
}

/// The rule's value in words.
pub fn value_text(rule: &Rule, r: &RuleOutcome) -> String {
    let Some(v) = r.value else {
        return "-".into();
    };
    let mut s = match rule.statistic {
        Statistic::Fraction(_) | Statistic::Confidence { .. } => {
            format!("{} % hold", number(100.0 * v))
        }
        Statistic::All if rule.metric.flag => format!("{} violating", number(v)),
        _ => {
            let mut s = number(v);
            if !rule.metric.unit.is_empty() {
                s.push(' ');
                s.push_str(rule.metric.unit);
            }
            s
        }
    };
    if let Some(c) = r.confidence {
        let _ = write!(s, " (confidence {} %)", number(100.0 * c));
    }
    if let (Statistic::All, false, Some(w)) = (rule.statistic, rule.metric.flag, r.worst.first()) {
        let _ = write!(s, " (case {})", w.0.case_id);
    }
    s
}

fn where_text(config: &str, lp: &str) -> String {
    if lp.is_empty() {
        config.to_owned()
    } else {
        format!("{config}/{lp}")
    }
}

/// Rows of the summary table: check, scope, statistic, value, bound, result.
fn rows(o: &GateOutcome, t: &Thresholds) -> Vec<[String; 6]> {
    let mut rows = vec![[
        "results complete".to_owned(),
        "all cases".to_owned(),
        "every case".to_owned(),
        format!(
            "{} of {} present, {} failed",
            o.cases_total - o.cases_missing,
            o.cases_total,
            o.cases_failed
        ),
        "none missing".to_owned(),
        pass_fail(o.complete()).to_owned(),
    ]];
    for (r, rule) in o.rules.iter().zip(&t.rules) {
        let mut value = value_text(rule, r);
        if let Some(b) = r.baseline {
            let _ = write!(value, " [baseline {}]", b.map_or("-".into(), number));
        }
        rows.push([
            r.name.clone(),
            r.scope.clone(),
            statistic_text(rule),
            value,
            bound_text(rule),
            pass_fail(r.passed).to_owned(),
        ]);
    }
    rows
}

fn pass_fail(ok: bool) -> &'static str {
    if ok {
        "pass"
    } else {
        "FAIL"
    }
}

/// Lines explaining each failure: reasons, worst cases and their parameters.
fn details(o: &GateOutcome, t: &Thresholds) -> Vec<(String, Vec<String>)> {
    let mut out = Vec::new();
    if !o.complete() {
        let mut lines = o.gaps.clone();
        if o.cases_missing > 0 {
            lines.push(format!(
                "{} planned cases have no row in `cases`",
                o.cases_missing
            ));
        }
        out.push(("results complete".to_owned(), lines));
    }
    for (r, rule) in o.rules.iter().zip(&t.rules) {
        if r.passed {
            continue;
        }
        let mut lines = r.reasons.clone();
        for (w, params) in &r.worst {
            let value = w.value.map_or("not computed".into(), |v| {
                if rule.metric.flag {
                    (v != 0.0).to_string()
                } else {
                    number(v)
                }
            });
            let p: Vec<String> = params
                .iter()
                .map(|(k, v)| format!("{k} = {}", number(*v)))
                .collect();
            lines.push(format!(
                "case {} ({}): {} = {}{}",
                w.case_id,
                where_text(w.config, w.lp),
                rule.metric.name,
                value,
                if p.is_empty() {
                    String::new()
                } else {
                    format!("; {}", p.join(", "))
                }
            ));
        }
        out.push((r.name.clone(), lines));
    }
    if o.cases_failed > 0 {
        let lines = o
            .failures
            .iter()
            .map(|(k, e)| format!("case {k}: {e}"))
            .collect();
        out.push((
            format!("{} failed cases (first listed)", o.cases_failed),
            lines,
        ));
    }
    out
}

/// The table printed by `disperse gate`.
pub fn text(o: &GateOutcome, t: &Thresholds) -> String {
    let header = ["check", "scope", "statistic", "value", "bound", "result"].map(str::to_owned);
    let rows = rows(o, t);
    let mut width = [0usize; 6];
    for r in std::iter::once(&header).chain(&rows) {
        for (w, c) in width.iter_mut().zip(r) {
            *w = (*w).max(c.chars().count());
        }
    }
    let mut s = format!("gate `{}` ({}): ", o.name, t.file);
    s.push_str(if o.passed() { "pass\n\n" } else { "FAIL\n\n" });
    for r in std::iter::once(&header).chain(&rows) {
        let cells: Vec<String> = r
            .iter()
            .zip(width)
            .map(|(c, w)| format!("{c}{}", " ".repeat(w - c.chars().count())))
            .collect();
        s.push_str(cells.join("  ").trim_end());
        s.push('\n');
    }
    for (name, lines) in details(o, t) {
        let _ = write!(s, "\n{name}:\n");
        for l in lines {
            let _ = writeln!(s, "  {l}");
        }
    }
    s
}

fn md_cell(s: &str) -> String {
    s.replace('|', "\\|")
}

/// A Markdown summary (for a CI job summary or a pull-request comment).
pub fn markdown(o: &GateOutcome, t: &Thresholds) -> String {
    let mut s = format!(
        "## Margin gate `{}`: {}\n\n| check | scope | statistic | value | bound | result |\n|---|---|---|---|---|---|\n",
        md_cell(&o.name),
        if o.passed() { "pass" } else { "**FAIL**" }
    );
    for r in rows(o, t) {
        let mut cells: Vec<String> = r.iter().map(|c| md_cell(c)).collect();
        if cells[5] == "FAIL" {
            cells[5] = "**FAIL**".into();
        }
        let _ = writeln!(s, "| {} |", cells.join(" | "));
    }
    for (name, lines) in details(o, t) {
        let _ = write!(s, "\n### {}\n\n", md_cell(&name));
        for l in lines {
            let _ = writeln!(s, "- {}", md_cell(&l));
        }
    }
    s
}

/// Escapes text for XML content and attributes (control characters other than tab, CR and
/// LF are not allowed in XML 1.0 and are dropped).
pub fn xml_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' | '\n' | '\r' => out.push(c),
            c if (c as u32) < 0x20 => {}
            c => out.push(c),
        }
    }
    out
}

/// JUnit XML: one test case per check (the completeness check and each rule), a `failure`
/// for each failed one. The layout CI systems read (Jenkins, GitLab, GitHub reporters).
pub fn junit(o: &GateOutcome, t: &Thresholds) -> String {
    let rows = rows(o, t);
    let details = details(o, t);
    let failures = rows.iter().filter(|r| r[5] == "FAIL").count();
    let mut s = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let _ = writeln!(
        s,
        "<testsuites name=\"disperse gate\" tests=\"{}\" failures=\"{failures}\" errors=\"0\">",
        rows.len()
    );
    let _ = writeln!(
        s,
        "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{failures}\" errors=\"0\" skipped=\"0\">",
        xml_escape(&o.name),
        rows.len()
    );
    for r in &rows {
        let _ = write!(
            s,
            "    <testcase classname=\"disperse.gate.{}\" name=\"{}\"",
            xml_escape(&o.name),
            xml_escape(&r[0])
        );
        if r[5] == "FAIL" {
            let body = details
                .iter()
                .find(|(n, _)| *n == r[0])
                .map(|(_, l)| l.join("\n"))
                .unwrap_or_default();
            let _ = write!(
                s,
                ">\n      <failure message=\"{}\" type=\"threshold\">{}</failure>\n    </testcase>\n",
                xml_escape(&format!("{}: {} ({}), {}", r[1], r[3], r[2], r[4])),
                xml_escape(&body)
            );
        } else {
            let _ = writeln!(s, " />");
        }
    }
    s.push_str("  </testsuite>\n</testsuites>\n");
    s
}

/// JUnit XML for a gate that could not be judged: one test case with an `error`.
pub fn junit_error(name: &str, message: &str) -> String {
    format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuites name=\"disperse gate\" tests=\"1\" failures=\"0\" errors=\"1\">\n  <testsuite name=\"{n}\" tests=\"1\" failures=\"0\" errors=\"1\" skipped=\"0\">\n    <testcase classname=\"disperse.gate.{n}\" name=\"results readable\">\n      <error message=\"{m}\" type=\"unusable input\">{m}</error>\n    </testcase>\n  </testsuite>\n</testsuites>\n",
        n = xml_escape(name),
        m = xml_escape(message)
    )
}

fn json_number(x: Option<f64>) -> serde_json::Value {
    match x {
        None => serde_json::Value::Null,
        Some(v) if v.is_infinite() => (if v > 0.0 { "+inf" } else { "-inf" }).into(),
        Some(v) => v.into(),
    }
}

/// The outcome as JSON (infinities as the strings `"+inf"`/`"-inf"`, absent values as null).
pub fn json(o: &GateOutcome) -> serde_json::Value {
    use serde_json::json;
    let rules: Vec<_> = o
        .rules
        .iter()
        .map(|r| {
            let worst: Vec<_> = r
                .worst
                .iter()
                .map(|(w, params)| {
                    let p: serde_json::Map<String, serde_json::Value> = params
                        .iter()
                        .map(|(k, v)| (k.clone(), json_number(Some(*v))))
                        .collect();
                    json!({"case_id": w.case_id, "value": json_number(w.value), "config": w.config,
                           "loop": w.lp, "parameters": p})
                })
                .collect();
            json!({
                "name": r.name, "scope": r.scope, "passed": r.passed, "cases": r.cases,
                "violating": r.violating, "unavailable": r.unavailable,
                "value": json_number(r.value), "confidence": json_number(r.confidence),
                "baseline": r.baseline.map(json_number), "regression": json_number(r.regression),
                "reasons": r.reasons, "worst": worst,
            })
        })
        .collect();
    json!({
        "gate": o.name, "passed": o.passed(), "complete": o.complete(),
        "cases_total": o.cases_total, "cases_ok": o.cases_ok, "cases_failed": o.cases_failed,
        "cases_missing": o.cases_missing, "gaps": o.gaps, "rules": rules,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_read_well() {
        assert_eq!(number(6.0), "6");
        assert_eq!(number(f64::INFINITY), "+inf");
        assert_eq!(number(12.3456), "12.35");
        assert_eq!(number(0.0012345), "0.001234");
        assert_eq!(number(-1.23456), "-1.235");
        assert_eq!(number(1.5e-12), "1.500e-12");
    }

    #[test]
    fn xml_is_escaped() {
        assert_eq!(xml_escape("a<b & \"c\"\u{1}"), "a&lt;b &amp; &quot;c&quot;");
    }
}
