//! Small arithmetic expressions for case files: `"4*0.3*y*(0.41-y)/0.41^2"`.
//!
//! Variables `x y z t`, constants `pi e`, operators `+ - * / ^`, functions
//! `sin cos tan exp log sqrt abs tanh min max`, and user constants given in
//! the case file. Parsed once into a tree, evaluated per point.

use crate::error::clip;
use std::collections::BTreeMap;

/// The most tokens an expression may have: evaluation, differentiation and
/// dropping walk the tree recursively, so its size must stay bounded.
pub const MAX_TOKENS: usize = 2000;
/// The deepest nesting of parentheses, unary signs, powers and calls.
pub const MAX_NESTING: usize = 100;

#[derive(Debug, Clone, PartialEq)]
enum Node {
    Num(f64),
    Var(usize), // 0..3 = x y z t
    Neg(Box<Node>),
    Bin(char, Box<Node>, Box<Node>),
    Call(Func, Vec<Node>),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Func {
    Sin,
    Cos,
    Tan,
    Exp,
    Log,
    Sqrt,
    Abs,
    Tanh,
    Min,
    Max,
}

/// A parsed expression.
#[derive(Debug, Clone, PartialEq)]
pub struct Expr {
    root: Node,
    pub source: String,
}

impl Expr {
    pub fn constant(v: f64) -> Expr {
        Expr {
            root: Node::Num(v),
            source: format!("{v}"),
        }
    }

    pub fn parse(s: &str, constants: &BTreeMap<String, f64>) -> Result<Expr, String> {
        let tokens = tokenize(s)?;
        if tokens.len() > MAX_TOKENS {
            return Err(format!(
                "expression `{}` has {} tokens, more than {MAX_TOKENS}; split it with [constants] or simplify it",
                clip(s, 40),
                tokens.len()
            ));
        }
        let mut p = Parser {
            tokens,
            pos: 0,
            depth: 0,
            constants,
        };
        let root = p.expr()?;
        if p.pos != p.tokens.len() {
            return Err(format!(
                "unexpected `{}` in expression `{}`",
                clip(&p.tokens[p.pos].text(), 20),
                clip(s, 60)
            ));
        }
        Ok(Expr {
            root,
            source: s.to_owned(),
        })
    }

    /// Value at point `p` (missing coordinates are 0) and time `t`.
    #[inline]
    pub fn eval(&self, p: &[f64], t: f64) -> f64 {
        let mut v = [0.0; 4];
        v[..p.len().min(3)].copy_from_slice(&p[..p.len().min(3)]);
        v[3] = t;
        eval(&self.root, &v)
    }

    /// True when the expression has no x, y, z or t.
    pub fn is_constant(&self) -> bool {
        fn walk(n: &Node) -> bool {
            match n {
                Node::Num(_) => true,
                Node::Var(_) => false,
                Node::Neg(a) => walk(a),
                Node::Bin(_, a, b) => walk(a) && walk(b),
                Node::Call(_, args) => args.iter().all(walk),
            }
        }
        walk(&self.root)
    }
}

fn eval(n: &Node, v: &[f64; 4]) -> f64 {
    match n {
        Node::Num(x) => *x,
        Node::Var(i) => v[*i],
        Node::Neg(a) => -eval(a, v),
        Node::Bin(op, a, b) => {
            let (a, b) = (eval(a, v), eval(b, v));
            match op {
                '+' => a + b,
                '-' => a - b,
                '*' => a * b,
                '/' => a / b,
                _ => a.powf(b),
            }
        }
        Node::Call(f, args) => {
            let a = eval(&args[0], v);
            match f {
                Func::Sin => a.sin(),
                Func::Cos => a.cos(),
                Func::Tan => a.tan(),
                Func::Exp => a.exp(),
                Func::Log => a.ln(),
                Func::Sqrt => a.sqrt(),
                Func::Abs => a.abs(),
                Func::Tanh => a.tanh(),
                Func::Min => a.min(eval(&args[1], v)),
                Func::Max => a.max(eval(&args[1], v)),
            }
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(f64),
    Ident(String),
    Op(char),
}

impl Tok {
    fn text(&self) -> String {
        match self {
            Tok::Num(x) => x.to_string(),
            Tok::Ident(s) => s.clone(),
            Tok::Op(c) => c.to_string(),
        }
    }
}

fn tokenize(s: &str) -> Result<Vec<Tok>, String> {
    let c: Vec<char> = s.chars().collect();
    let mut i = 0;
    let mut out = Vec::new();
    while i < c.len() {
        let ch = c[i];
        if ch.is_whitespace() {
            i += 1;
        } else if ch.is_ascii_digit() || ch == '.' {
            let st = i;
            while i < c.len() && (c[i].is_ascii_digit() || c[i] == '.') {
                i += 1;
            }
            if i < c.len() && (c[i] == 'e' || c[i] == 'E') {
                let save = i;
                i += 1;
                if i < c.len() && (c[i] == '+' || c[i] == '-') {
                    i += 1;
                }
                if i < c.len() && c[i].is_ascii_digit() {
                    while i < c.len() && c[i].is_ascii_digit() {
                        i += 1;
                    }
                } else {
                    i = save;
                }
            }
            let t: String = c[st..i].iter().collect();
            out.push(Tok::Num(t.parse().map_err(|_| {
                format!("bad number `{}` in expression `{}`", clip(&t, 20), clip(s, 60))
            })?));
        } else if ch.is_ascii_alphabetic() || ch == '_' {
            let st = i;
            while i < c.len() && (c[i].is_ascii_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            out.push(Tok::Ident(c[st..i].iter().collect()));
        } else if "+-*/^(),".contains(ch) {
            out.push(Tok::Op(ch));
            i += 1;
        } else {
            return Err(format!(
                "unexpected character `{}` in expression `{}`",
                ch.escape_default(),
                clip(s, 60)
            ));
        }
    }
    Ok(out)
}

struct Parser<'a> {
    tokens: Vec<Tok>,
    pos: usize,
    /// Current nesting, bounded by [`MAX_NESTING`] (the parser recurses).
    depth: usize,
    constants: &'a BTreeMap<String, f64>,
}

impl Parser<'_> {
    fn peek(&self) -> Option<&Tok> {
        self.tokens.get(self.pos)
    }
    fn eat(&mut self, op: char) -> bool {
        self.eat_any(&[op]).is_some()
    }
    /// The first of `ops` that is the next token, consumed.
    fn eat_any(&mut self, ops: &[char]) -> Option<char> {
        let op = ops.iter().copied().find(|&op| self.peek() == Some(&Tok::Op(op)))?;
        self.pos += 1;
        Some(op)
    }
    /// Operands parsed by `operand`, joined left-associatively by `ops`.
    fn left_chain(&mut self, ops: &[char], operand: fn(&mut Self) -> Result<Node, String>) -> Result<Node, String> {
        let mut a = operand(self)?;
        while let Some(op) = self.eat_any(ops) {
            a = Node::Bin(op, Box::new(a), Box::new(operand(self)?));
        }
        Ok(a)
    }
    fn expr(&mut self) -> Result<Node, String> {
        self.left_chain(&['+', '-'], Self::term)
    }
    fn term(&mut self) -> Result<Node, String> {
        self.left_chain(&['*', '/'], Self::unary)
    }
    fn unary(&mut self) -> Result<Node, String> {
        self.depth += 1;
        if self.depth > MAX_NESTING {
            return Err(format!(
                "expression nested deeper than {MAX_NESTING} levels (parentheses, signs, powers or calls); simplify it"
            ));
        }
        let node = if self.eat('-') {
            self.unary().map(|a| Node::Neg(Box::new(a)))
        } else if self.eat('+') {
            self.unary()
        } else {
            self.power()
        };
        self.depth -= 1;
        node
    }
    fn power(&mut self) -> Result<Node, String> {
        let base = self.atom()?;
        if self.eat('^') {
            // Right associative, binds tighter than unary minus on the left.
            let exp = self.unary()?;
            return Ok(Node::Bin('^', Box::new(base), Box::new(exp)));
        }
        Ok(base)
    }
    fn atom(&mut self) -> Result<Node, String> {
        let tok = self.peek().cloned().ok_or("expression ends too early")?;
        self.pos += 1;
        match tok {
            Tok::Num(x) => Ok(Node::Num(x)),
            Tok::Op('(') => {
                let e = self.expr()?;
                if !self.eat(')') {
                    return Err("missing `)`".into());
                }
                Ok(e)
            }
            Tok::Ident(name) => {
                let func = match name.as_str() {
                    "sin" => Some(Func::Sin),
                    "cos" => Some(Func::Cos),
                    "tan" => Some(Func::Tan),
                    "exp" => Some(Func::Exp),
                    "log" => Some(Func::Log),
                    "sqrt" => Some(Func::Sqrt),
                    "abs" => Some(Func::Abs),
                    "tanh" => Some(Func::Tanh),
                    "min" => Some(Func::Min),
                    "max" => Some(Func::Max),
                    _ => None,
                };
                if let Some(f) = func {
                    if !self.eat('(') {
                        return Err(format!("`{name}` needs parentheses: {name}(...)"));
                    }
                    let mut args = vec![self.expr()?];
                    while self.eat(',') {
                        args.push(self.expr()?);
                    }
                    if !self.eat(')') {
                        return Err(format!("missing `)` after arguments of `{name}`"));
                    }
                    let want = if matches!(f, Func::Min | Func::Max) { 2 } else { 1 };
                    if args.len() != want {
                        return Err(format!("`{name}` takes {want} argument(s), got {}", args.len()));
                    }
                    return Ok(Node::Call(f, args));
                }
                match name.as_str() {
                    "x" => Ok(Node::Var(0)),
                    "y" => Ok(Node::Var(1)),
                    "z" => Ok(Node::Var(2)),
                    "t" => Ok(Node::Var(3)),
                    "pi" => Ok(Node::Num(std::f64::consts::PI)),
                    "e" => Ok(Node::Num(std::f64::consts::E)),
                    _ => self.constants.get(&name).map(|v| Node::Num(*v)).ok_or_else(|| {
                        format!(
                            "unknown name `{}` (use x, y, z, t, pi, e, a function, or a key of [constants])",
                            clip(&name, 40)
                        )
                    }),
                }
            }
            Tok::Op(c) => Err(format!("unexpected `{c}`")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    fn ev(s: &str, p: &[f64]) -> f64 {
        Expr::parse(s, &BTreeMap::new()).unwrap().eval(p, 0.5)
    }
    #[test]
    fn precedence_and_functions() {
        assert_eq!(ev("1+2*3", &[]), 7.0);
        assert_eq!(ev("-2^2", &[]), -4.0);
        assert_eq!(ev("2^3^2", &[]), 512.0);
        assert_eq!(ev("(1+2)*3", &[]), 9.0);
        assert!((ev("sin(pi*x)", &[0.5]) - 1.0).abs() < 1e-15);
        assert_eq!(ev("max(x, y) + t", &[1.0, 2.0]), 2.5);
        assert_eq!(ev("1.5e-3*2", &[]), 3e-3);
        assert_eq!(ev("4*0.3*y*(0.41-y)/0.41^2", &[0.0, 0.205]), 0.3);
        let mut c = BTreeMap::new();
        c.insert("U".to_string(), 2.0);
        assert_eq!(Expr::parse("U*x", &c).unwrap().eval(&[3.0], 0.0), 6.0);
        assert!(Expr::parse("foo", &c).is_err());
        assert!(Expr::parse("sin x", &c).is_err());
        assert!(Expr::parse("(1+2", &c).is_err());
        assert!(Expr::parse("1+", &c).is_err());
        assert!(Expr::parse("3", &c).unwrap().is_constant());
    }

    #[test]
    fn deep_or_huge_expressions_are_refused_without_overflowing_the_stack() {
        let c = BTreeMap::new();
        let deep_minus = format!("{}x", "-".repeat(1500));
        assert!(Expr::parse(&deep_minus, &c).unwrap_err().contains("nested deeper than"));
        let deep_parens = format!("{}x{}", "(".repeat(900), ")".repeat(900));
        assert!(Expr::parse(&deep_parens, &c)
            .unwrap_err()
            .contains("nested deeper than"));
        let huge = format!("{}x", "-".repeat(40_000));
        assert!(Expr::parse(&huge, &c).unwrap_err().contains("tokens"));
        let tower = vec!["x"; 20_000].join("^");
        let e = Expr::parse(&tower, &c).unwrap_err();
        assert!(e.contains("tokens") && e.len() < 200, "{e}");
        let long_sum = vec!["x"; 900].join("+");
        assert!(Expr::parse(&long_sum, &c).is_ok());
        // Just inside the nesting limit parses and evaluates.
        let ok = format!("{}x{}", "(".repeat(MAX_NESTING - 1), ")".repeat(MAX_NESTING - 1));
        assert_eq!(Expr::parse(&ok, &c).unwrap().eval(&[2.0], 0.0), 2.0);
        let long_name = "q".repeat(10_000);
        assert!(Expr::parse(&long_name, &c).unwrap_err().len() < 200);
    }
}

impl Expr {
    /// Symbolic derivative with respect to variable `var` (0..3 = x y z t).
    pub fn derivative(&self, var: usize) -> Result<Expr, String> {
        Ok(Expr {
            root: simplify(diff(&self.root, var)?),
            source: format!("d/d{}({})", ["x", "y", "z", "t"][var], self.source),
        })
    }
}

fn num(v: f64) -> Node {
    Node::Num(v)
}
fn bin(op: char, a: Node, b: Node) -> Node {
    Node::Bin(op, Box::new(a), Box::new(b))
}
fn call(f: Func, a: Node) -> Node {
    Node::Call(f, vec![a])
}

fn diff(n: &Node, v: usize) -> Result<Node, String> {
    Ok(match n {
        Node::Num(_) => num(0.0),
        Node::Var(i) => num(if *i == v { 1.0 } else { 0.0 }),
        Node::Neg(a) => Node::Neg(Box::new(diff(a, v)?)),
        Node::Bin(op, a, b) => {
            let (da, db) = (diff(a, v)?, diff(b, v)?);
            let (a, b) = ((**a).clone(), (**b).clone());
            match op {
                '+' => bin('+', da, db),
                '-' => bin('-', da, db),
                '*' => bin('+', bin('*', da, b), bin('*', a, db)),
                '/' => bin(
                    '/',
                    bin('-', bin('*', da, b.clone()), bin('*', a, db)),
                    bin('*', b.clone(), b),
                ),
                _ => {
                    if let Node::Num(p) = b {
                        bin('*', bin('*', num(p), bin('^', a, num(p - 1.0))), da)
                    } else {
                        // d(a^b) = a^b (b' ln a + b a'/a)
                        let ab = bin('^', a.clone(), b.clone());
                        bin(
                            '*',
                            ab,
                            bin(
                                '+',
                                bin('*', db, call(Func::Log, a.clone())),
                                bin('/', bin('*', b, da), a),
                            ),
                        )
                    }
                }
            }
        }
        Node::Call(f, args) => {
            let a = args[0].clone();
            let da = diff(&a, v)?;
            let outer = match f {
                Func::Sin => call(Func::Cos, a),
                Func::Cos => Node::Neg(Box::new(call(Func::Sin, a))),
                Func::Tan => bin('/', num(1.0), bin('^', call(Func::Cos, a), num(2.0))),
                Func::Exp => call(Func::Exp, a),
                Func::Log => bin('/', num(1.0), a),
                Func::Sqrt => bin('/', num(0.5), call(Func::Sqrt, a)),
                Func::Abs => bin('/', a.clone(), call(Func::Abs, a)),
                Func::Tanh => bin('-', num(1.0), bin('^', call(Func::Tanh, a), num(2.0))),
                Func::Min | Func::Max => {
                    return Err("cannot differentiate min/max; give the gradient explicitly".into())
                }
            };
            bin('*', outer, da)
        }
    })
}

fn simplify(n: Node) -> Node {
    match n {
        Node::Bin(op, a, b) => {
            let (a, b) = (simplify(*a), simplify(*b));
            match (op, &a, &b) {
                ('*', Node::Num(z), _) | ('*', _, Node::Num(z)) if *z == 0.0 => num(0.0),
                ('*', Node::Num(o), _) if *o == 1.0 => b,
                ('*', _, Node::Num(o)) if *o == 1.0 => a,
                ('+', Node::Num(z), _) if *z == 0.0 => b,
                ('+', _, Node::Num(z)) | ('-', _, Node::Num(z)) if *z == 0.0 => a,
                (_, Node::Num(x), Node::Num(y)) => num(eval(&bin(op, num(*x), num(*y)), &[0.0; 4])),
                _ => bin(op, a, b),
            }
        }
        Node::Neg(a) => match simplify(*a) {
            Node::Num(x) => num(-x),
            s => Node::Neg(Box::new(s)),
        },
        Node::Call(f, args) => Node::Call(f, args.into_iter().map(simplify).collect()),
        other => other,
    }
}

#[cfg(test)]
mod derivative_tests {
    use super::*;
    #[test]
    fn derivatives_match_finite_differences() {
        let c = BTreeMap::new();
        for s in [
            "sin(pi*x)*cos(2*y)",
            "x^3*exp(-y)",
            "sqrt(1+x^2)/(2+y)",
            "tanh(x*y)+log(1+x)",
            "x^y",
        ] {
            let e = Expr::parse(s, &c).unwrap();
            let p = [0.3, 0.7];
            for v in 0..2 {
                let d = e.derivative(v).unwrap().eval(&p, 0.0);
                let h = 1e-6;
                let mut pp = p;
                let mut pm = p;
                pp[v] += h;
                pm[v] -= h;
                let fd = (e.eval(&pp, 0.0) - e.eval(&pm, 0.0)) / (2.0 * h);
                assert!((d - fd).abs() < 1e-7 * (1.0 + fd.abs()), "{s} d/d{v}: {d} vs {fd}");
            }
        }
    }
}
