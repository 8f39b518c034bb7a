//! Rational transfer functions in s, parsed from text such as `10/(s*(s+1)*(s+10))`.
//!
//! Grammar: numbers, `s`, `+ - * /`, `^` with a non-negative integer exponent, parentheses;
//! juxtaposition is not multiplication (write `2*s`). Errors name the column.
//!
//! Limits, so that any text parses in bounded time and stack: parentheses and unary signs
//! nest at most [`MAX_NESTING`] deep, and no polynomial formed on the way exceeds degree
//! [`MAX_DEGREE`] (each `+`, `-` and `/` multiplies denominators, so without a bound a short
//! expression such as `((s+1)^64)^64)^64` would ask for a polynomial of degree 262 144).

use faer::c64;

/// Deepest nesting of parentheses and unary signs accepted.
pub const MAX_NESTING: usize = 100;

/// Highest degree of a numerator or denominator accepted, intermediate results included.
pub const MAX_DEGREE: usize = 128;

/// N(s)/D(s) with coefficients in ascending powers of s.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

/// A parse error at a 1-based column of the expression.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("column {column}: {message}")]
pub struct TfError {
    pub column: usize,
    pub message: String,
}

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

fn poly_add(a: &[f64], b: &[f64], sign: f64) -> Vec<f64> {
    let mut out = vec![0.0; a.len().max(b.len())];
    for (i, x) in a.iter().enumerate() {
        out[i] += x;
    }
    for (i, y) in b.iter().enumerate() {
        out[i] += sign * y;
    }
    out
}

fn poly_eval(p: &[f64], s: c64) -> c64 {
    p.iter()
        .rev()
        .fold(c64::new(0.0, 0.0), |acc, &c| acc * s + c)
}

impl TransferFunction {
    /// Degree of the larger of numerator and denominator (as stored, zeros not trimmed).
    fn degree(&self) -> usize {
        self.num.len().max(self.den.len()) - 1
    }
    fn constant(k: f64) -> Self {
        TransferFunction {
            num: vec![k],
            den: vec![1.0],
        }
    }
    fn mul(&self, o: &Self) -> Self {
        TransferFunction {
            num: poly_mul(&self.num, &o.num),
            den: poly_mul(&self.den, &o.den),
        }
    }
    fn div(&self, o: &Self) -> Self {
        TransferFunction {
            num: poly_mul(&self.num, &o.den),
            den: poly_mul(&self.den, &o.num),
        }
    }
    fn add(&self, o: &Self, sign: f64) -> Self {
        TransferFunction {
            num: poly_add(
                &poly_mul(&self.num, &o.den),
                &poly_mul(&o.num, &self.den),
                sign,
            ),
            den: poly_mul(&self.den, &o.den),
        }
    }

    /// G(jω).
    pub fn eval(&self, w: f64) -> c64 {
        let s = c64::new(0.0, w);
        poly_eval(&self.num, s) / poly_eval(&self.den, s)
    }

    /// Parses an expression in s.
    pub fn parse(text: &str) -> Result<TransferFunction, TfError> {
        let mut p = Parser {
            b: text.as_bytes(),
            i: 0,
            depth: 0,
        };
        let tf = p.expr()?;
        p.ws();
        if p.i < p.b.len() {
            return Err(p.err(format!("unexpected `{}`", p.b[p.i] as char)));
        }
        if tf.den.iter().all(|&c| c == 0.0) {
            return Err(TfError {
                column: 1,
                message: "the denominator is identically zero".into(),
            });
        }
        if tf.num.iter().chain(&tf.den).any(|c| !c.is_finite()) {
            return Err(TfError {
                column: 1,
                message: "a coefficient is not finite".into(),
            });
        }
        Ok(tf)
    }
}

struct Parser<'a> {
    b: &'a [u8],
    i: usize,
    /// Current nesting of parentheses and unary signs.
    depth: usize,
}

impl Parser<'_> {
    fn err(&self, message: impl Into<String>) -> TfError {
        TfError {
            column: self.i + 1,
            message: message.into(),
        }
    }
    /// Refuses an operation at column `at + 1` whose result could exceed [`MAX_DEGREE`]
    /// (the sum of the operands' degrees bounds that of any of `+ - * /`).
    fn check_degree(&self, at: usize, degree: usize) -> Result<(), TfError> {
        if degree > MAX_DEGREE {
            return Err(TfError {
                column: at + 1,
                message: format!(
                    "the expression reaches degree {degree} in s; at most {MAX_DEGREE} is accepted"
                ),
            });
        }
        Ok(())
    }
    /// Enters one level of nesting (a parenthesis or a unary sign at `self.i`).
    fn enter(&mut self) -> Result<(), TfError> {
        if self.depth >= MAX_NESTING {
            return Err(self.err(format!(
                "parentheses and signs nest more than {MAX_NESTING} deep"
            )));
        }
        self.depth += 1;
        Ok(())
    }
    fn ws(&mut self) {
        while self.i < self.b.len() && self.b[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.b.get(self.i).copied()
    }
    fn expr(&mut self) -> Result<TransferFunction, TfError> {
        let mut acc = self.term()?;
        while let Some(c @ (b'+' | b'-')) = self.peek() {
            let at = self.i;
            self.i += 1;
            let t = self.term()?;
            self.check_degree(at, acc.degree() + t.degree())?;
            acc = acc.add(&t, if c == b'+' { 1.0 } else { -1.0 });
        }
        Ok(acc)
    }
    fn term(&mut self) -> Result<TransferFunction, TfError> {
        let mut acc = self.power()?;
        while let Some(c @ (b'*' | b'/')) = self.peek() {
            let at = self.i;
            self.i += 1;
            let f = self.power()?;
            self.check_degree(at, acc.degree() + f.degree())?;
            acc = if c == b'*' { acc.mul(&f) } else { acc.div(&f) };
        }
        Ok(acc)
    }
    fn power(&mut self) -> Result<TransferFunction, TfError> {
        let base = self.unary()?;
        if self.peek() == Some(b'^') {
            self.i += 1;
            self.ws();
            let start = self.i;
            while self.i < self.b.len() && self.b[self.i].is_ascii_digit() {
                self.i += 1;
            }
            let n: u32 = std::str::from_utf8(&self.b[start..self.i])
                .ok()
                .and_then(|t| t.parse().ok())
                .filter(|&n| n <= 64)
                .ok_or_else(|| TfError {
                    column: start + 1,
                    message: "expected an integer exponent from 0 to 64".into(),
                })?;
            self.check_degree(start, base.degree() * n as usize)?;
            let mut out = TransferFunction::constant(1.0);
            for _ in 0..n {
                out = out.mul(&base);
            }
            return Ok(out);
        }
        Ok(base)
    }
    fn unary(&mut self) -> Result<TransferFunction, TfError> {
        match self.peek() {
            Some(b'-') => {
                self.enter()?;
                self.i += 1;
                let u = self.unary()?.mul(&TransferFunction::constant(-1.0));
                self.depth -= 1;
                Ok(u)
            }
            Some(b'+') => {
                self.enter()?;
                self.i += 1;
                let u = self.unary()?;
                self.depth -= 1;
                Ok(u)
            }
            _ => self.primary(),
        }
    }
    fn primary(&mut self) -> Result<TransferFunction, TfError> {
        match self.peek() {
            Some(b'(') => {
                self.enter()?;
                self.i += 1;
                let e = self.expr()?;
                if self.peek() != Some(b')') {
                    return Err(self.err("expected `)`"));
                }
                self.i += 1;
                self.depth -= 1;
                Ok(e)
            }
            Some(b's') => {
                self.i += 1;
                Ok(TransferFunction {
                    num: vec![0.0, 1.0],
                    den: vec![1.0],
                })
            }
            Some(c) if c.is_ascii_digit() || c == b'.' => {
                let start = self.i;
                while self.i < self.b.len()
                    && (self.b[self.i].is_ascii_digit()
                        || self.b[self.i] == b'.'
                        || self.b[self.i] == b'e'
                        || self.b[self.i] == b'E'
                        || ((self.b[self.i] == b'-' || self.b[self.i] == b'+')
                            && matches!(self.b[self.i - 1], b'e' | b'E')))
                {
                    self.i += 1;
                }
                let t = std::str::from_utf8(&self.b[start..self.i]).unwrap_or("");
                t.parse::<f64>()
                    .map(TransferFunction::constant)
                    .map_err(|_| TfError {
                        column: start + 1,
                        message: format!("`{t}` is not a number"),
                    })
            }
            Some(c) => Err(self.err(format!(
                "unexpected `{}`; expected a number, `s` or `(`",
                c as char
            ))),
            None => Err(self.err("unexpected end of the expression")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_evaluates() {
        let g = TransferFunction::parse("10/(s*(s+1)*(s+10))").unwrap();
        let w = 3.0;
        let s = c64::new(0.0, w);
        let expect = c64::new(10.0, 0.0) / (s * (s + 1.0) * (s + 10.0));
        assert!((g.eval(w) - expect).norm() < 1e-15 * expect.norm());
        let h = TransferFunction::parse("2.5e-1*(s+1)^2/s^3 - 1").unwrap();
        let expect = c64::new(0.25, 0.0) * (s + 1.0) * (s + 1.0) / (s * s * s) - 1.0;
        assert!((h.eval(w) - expect).norm() < 1e-14 * expect.norm());
    }

    #[test]
    fn errors_name_the_column() {
        assert_eq!(TransferFunction::parse("1/(s+1").unwrap_err().column, 7);
        assert_eq!(TransferFunction::parse("1/(s+x)").unwrap_err().column, 6);
        assert!(TransferFunction::parse("s^").is_err());
        assert!(TransferFunction::parse("1/(s-s)")
            .unwrap_err()
            .message
            .contains("identically zero"));
    }

    /// Found by fuzzing (`fuzz/artifacts/tf/`): deep nesting overflowed the stack, and
    /// denominators multiplied by `+ - /` and raised by `^` grew without bound (a hang).
    #[test]
    fn nesting_and_degree_are_bounded() {
        let deep = format!("{}s{}", "(".repeat(50_000), ")".repeat(50_000));
        let e = TransferFunction::parse(&deep).unwrap_err();
        assert_eq!(e.column, MAX_NESTING + 1, "{e}");
        assert!(TransferFunction::parse(&format!("{}s", "-".repeat(100_000))).is_err());
        let ok = format!("{}s{}", "(".repeat(MAX_NESTING), ")".repeat(MAX_NESTING));
        assert!(TransferFunction::parse(&ok).is_ok());

        let e = TransferFunction::parse("((s+1)^64)^64").unwrap_err();
        assert!(e.message.contains("degree 4096"), "{e}");
        assert_eq!(e.column, 12);
        assert!(TransferFunction::parse("1/s+1/s^64").is_ok());
        assert!(TransferFunction::parse("(s+1)^64*(s+1)^64").is_ok());
        assert!(TransferFunction::parse("(s+1)^64*(s+1)^64*s").is_err());
        let sum = vec!["2/s^31"; 40].join("-");
        assert!(TransferFunction::parse(&sum)
            .unwrap_err()
            .message
            .contains("degree"));
    }
}
