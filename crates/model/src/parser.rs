//! Recursive-descent parser of the model language, with recovery at line ends so that every
//! syntax error of a file is reported in one go.

use crate::ast::*;
use crate::diag::Problem;
use crate::lexer::{lex, Tok, Token};
use bgfdi_expr::CmpOp;
use std::ops::Range;

type PResult<T> = Result<T, ()>;

/// Nesting limit for expressions and blocks: deeper input is refused with a message rather
/// than risking the stack.
const MAX_DEPTH: usize = 200;

/// Limit on an expression's tree depth, counting nesting and every further term of a chain
/// such as `a + b + c` (a left-deep tree): later passes recurse over expressions, so their
/// depth must stay bounded whatever the input.
const MAX_EXPR_DEPTH: usize = 400;

struct Parser<'s> {
    src: &'s str,
    toks: Vec<Token>,
    pos: usize,
    problems: Vec<Problem>,
    depth: usize,
    expr_depth: usize,
    /// Inside the expression of a `let` (hints about splitting into lets differ there).
    in_let: bool,
}

/// Parse a whole file.
pub fn parse(src: &str) -> (File, Vec<Problem>) {
    let mut problems = Vec::new();
    let toks = lex(src, &mut problems);
    let mut p = Parser {
        src,
        toks,
        pos: 0,
        problems,
        depth: 0,
        expr_depth: 0,
        in_let: false,
    };
    let stmts = p.block(false);
    (File { stmts }, p.problems)
}

/// Parse a lone expression.
pub fn parse_expr_only(src: &str) -> (Option<Expr>, Vec<Problem>) {
    let mut problems = Vec::new();
    let toks = lex(src, &mut problems);
    let mut p = Parser {
        src,
        toks,
        pos: 0,
        problems,
        depth: 0,
        expr_depth: 0,
        in_let: false,
    };
    let e = p.expr().ok();
    if e.is_some() && p.peek() != Tok::Eof {
        let t = p.cur();
        p.problems.push(
            Problem::error(
                "bgfdi::syntax",
                t.span(),
                format!("unexpected {} after the expression", t.tok.describe()),
            )
            .label("the expression ends before this"),
        );
    }
    (e, p.problems)
}

impl<'s> Parser<'s> {
    fn cur(&self) -> Token {
        self.toks[self.pos.min(self.toks.len() - 1)]
    }
    fn peek(&self) -> Tok {
        self.cur().tok
    }
    fn peek_at(&self, k: usize) -> Tok {
        self.toks[(self.pos + k).min(self.toks.len() - 1)].tok
    }
    fn text(&self, t: Token) -> &'s str {
        &self.src[t.span()]
    }
    fn bump(&mut self) -> Token {
        let t = self.cur();
        if self.pos < self.toks.len() - 1 {
            self.pos += 1;
        }
        t
    }
    fn eat(&mut self, tok: Tok) -> bool {
        if self.peek() == tok {
            self.bump();
            true
        } else {
            false
        }
    }
    fn at_keyword(&self, kw: &str) -> bool {
        self.peek() == Tok::Ident && self.text(self.cur()) == kw
    }

    fn err_expected(&mut self, what: &str) -> PResult<Token> {
        let t = self.cur();
        let found = match t.tok {
            Tok::Ident | Tok::Number => format!("`{}`", self.text(t)),
            other => other.describe().to_string(),
        };
        let span = if t.tok == Tok::Eof || t.tok == Tok::Newline {
            // Point just after the previous token: that is where something is missing.
            let prev_end = if self.pos > 0 {
                self.toks[self.pos - 1].end
            } else {
                0
            };
            prev_end..prev_end
        } else {
            t.span()
        };
        self.problems.push(
            Problem::error(
                "bgfdi::syntax",
                span,
                format!("expected {what}, found {found}"),
            )
            .label(format!("expected {what} here")),
        );
        Err(())
    }

    fn expect(&mut self, tok: Tok, what: &str) -> PResult<Token> {
        if self.peek() == tok {
            Ok(self.bump())
        } else {
            self.err_expected(what)
        }
    }

    fn ident(&mut self, what: &str) -> PResult<Name> {
        let t = self.expect(Tok::Ident, what)?;
        Ok(Name {
            text: self.text(t).to_string(),
            span: t.span(),
        })
    }

    /// `a.b.c`
    fn path(&mut self, what: &str) -> PResult<Name> {
        let first = self.ident(what)?;
        let mut text = first.text;
        let start = first.span.start;
        let mut end = first.span.end;
        while self.peek() == Tok::Dot && self.peek_at(1) == Tok::Ident {
            self.bump();
            let t = self.bump();
            text.push('.');
            text.push_str(self.text(t));
            end = t.end;
        }
        Ok(Name {
            text,
            span: start..end,
        })
    }

    fn string(&mut self) -> Option<String> {
        if self.peek() == Tok::Str {
            let t = self.bump();
            Some(unescape(&self.text(t)[1..self.text(t).len() - 1]))
        } else {
            None
        }
    }

    fn end_of_stmt(&mut self) -> PResult<()> {
        match self.peek() {
            Tok::Newline => {
                self.bump();
                Ok(())
            }
            Tok::Eof | Tok::RBrace => Ok(()),
            _ => self.err_expected("end of line").map(|_| ()),
        }
    }

    fn recover(&mut self) {
        loop {
            match self.peek() {
                Tok::Newline => {
                    self.bump();
                    return;
                }
                Tok::Eof | Tok::RBrace => return,
                Tok::LBrace => {
                    // Skip a whole nested block.
                    self.bump();
                    let mut depth = 1;
                    while depth > 0 && self.peek() != Tok::Eof {
                        match self.bump().tok {
                            Tok::LBrace => depth += 1,
                            Tok::RBrace => depth -= 1,
                            _ => {}
                        }
                    }
                }
                _ => {
                    self.bump();
                }
            }
        }
    }

    /// Statements until `}` (when `inner`) or end of file.
    fn block(&mut self, inner: bool) -> Vec<Stmt> {
        let mut out = Vec::new();
        loop {
            while self.eat(Tok::Newline) {}
            match self.peek() {
                Tok::Eof => {
                    return out;
                }
                Tok::RBrace if inner => return out,
                Tok::RBrace => {
                    let t = self.bump();
                    self.problems.push(
                        Problem::error("bgfdi::syntax", t.span(), "unmatched `}`")
                            .label("no block is open here"),
                    );
                    continue;
                }
                _ => {}
            }
            match self.stmt() {
                // A field is its port elements.
                Ok(Stmt::Field { ports, .. }) => out.extend(ports),
                Ok(s) => out.push(s),
                Err(()) => self.recover(),
            }
        }
    }

    fn stmt(&mut self) -> PResult<Stmt> {
        let t = self.cur();
        match t.tok {
            Tok::Number => {
                let txt = self.text(t);
                if (txt == "0" || txt == "1") && self.peek_at(1) == Tok::Ident {
                    self.bump();
                    let name = self.ident("a junction name")?;
                    let span = t.start..name.span.end;
                    self.end_of_stmt()?;
                    return Ok(Stmt::Junction {
                        one: txt == "1",
                        name,
                        span,
                    });
                }
                self.problems.push(
                    Problem::error(
                        "bgfdi::syntax",
                        t.span(),
                        format!("a statement cannot start with `{txt}`"),
                    )
                    .label("unexpected number")
                    .help("junctions are declared `0 name` or `1 name`"),
                );
                Err(())
            }
            Tok::Ident => {
                let kw = self.text(t);
                match kw {
                    "model" => self.model_stmt(),
                    "param" => self.param_stmt(),
                    "let" => self.let_stmt(),
                    "signal" => self.signal_stmt(),
                    "submodel" => self.submodel_stmt(),
                    "fault" => self.fault_stmt(),
                    "port" => self.port_stmt(),
                    "use" => self.use_stmt(),
                    "field" if self.peek_at(1) == Tok::Ident && self.peek_at(2) == Tok::Ident => {
                        self.field_stmt()
                    }
                    _ => {
                        let next = self.peek_at(1);
                        if next == Tok::Arrow || next == Tok::Dot {
                            return self.bond_stmt();
                        }
                        if next == Tok::Ident {
                            return self.element_stmt();
                        }
                        self.bump();
                        let hint = if next == Tok::Eq {
                            "parameters are declared `param NAME = VALUE [unit]`; derived values `let NAME = EXPR`"
                        } else {
                            "a statement is a declaration (`param`, `signal`, an element such as `R r1 = R_1`, a junction `0 j`/`1 j`, a sensor `Df v on j`) or bonds `a -> b`"
                        };
                        self.problems.push(
                            Problem::error(
                                "bgfdi::syntax",
                                t.span(),
                                format!("unexpected `{kw}` at the start of a statement"),
                            )
                            .label("not a keyword, element kind or bond")
                            .help(hint),
                        );
                        Err(())
                    }
                }
            }
            _ => {
                self.bump();
                self.problems.push(
                    Problem::error(
                        "bgfdi::syntax",
                        t.span(),
                        format!(
                            "unexpected {} at the start of a statement",
                            t.tok.describe()
                        ),
                    )
                    .label("a statement cannot start here"),
                );
                Err(())
            }
        }
    }

    fn model_stmt(&mut self) -> PResult<Stmt> {
        self.bump();
        let name = self.ident("the model name")?;
        let description = self.string();
        self.end_of_stmt()?;
        Ok(Stmt::Model { name, description })
    }

    fn param_stmt(&mut self) -> PResult<Stmt> {
        self.bump();
        let name = self.ident("a parameter name")?;
        self.expect(Tok::Eq, "`=` and the parameter's value")?;
        let value = self.expr()?;
        // `+- 15%` or `+- 0.2`: the declared uncertainty (BG-LFT adaptive thresholds),
        // after the unit (or before it).
        let mut uncertainty = self.uncertainty()?;
        let unit = if self.peek() == Tok::Unit {
            let t = self.bump();
            Some(self.text(t)[1..self.text(t).len() - 1].trim().to_string())
        } else {
            None
        };
        if uncertainty.is_none() {
            uncertainty = self.uncertainty()?;
        }
        let description = self.string();
        self.end_of_stmt()?;
        Ok(Stmt::Param {
            name,
            value,
            unit,
            uncertainty,
            description,
        })
    }

    /// `+- EXPR [%]`, if the next token is `+-`.
    fn uncertainty(&mut self) -> PResult<Option<(Expr, bool)>> {
        if !self.eat(Tok::PlusMinus) {
            return Ok(None);
        }
        let e = self.expr()?;
        let relative = self.eat(Tok::Percent);
        Ok(Some((e, relative)))
    }

    fn let_stmt(&mut self) -> PResult<Stmt> {
        self.bump();
        let name = self.ident("a name")?;
        self.expect(Tok::Eq, "`=`")?;
        self.in_let = true;
        let expr = self.expr();
        self.in_let = false;
        let expr = expr?;
        self.end_of_stmt()?;
        Ok(Stmt::Let { name, expr })
    }

    fn signal_stmt(&mut self) -> PResult<Stmt> {
        let start = self.bump().start;
        let name = self.ident("a signal name")?;
        self.expect(Tok::Eq, "`=` and the signal shape, e.g. `step(0)`")?;
        let kind = self.ident("a signal shape (constant, step, ramp, sine, table, csv)")?;
        self.expect(Tok::LParen, "`(`")?;
        let mut args = Vec::new();
        if self.peek() != Tok::RParen {
            loop {
                if self.peek() == Tok::Str {
                    let t = self.bump();
                    let s = unescape(&self.text(t)[1..self.text(t).len() - 1]);
                    args.push(SigArg::Str(s, t.span()));
                } else {
                    let a = self.expr()?;
                    if self.eat(Tok::Colon) {
                        let b = self.expr()?;
                        args.push(SigArg::Pair(a, b));
                    } else {
                        args.push(SigArg::Expr(a));
                    }
                }
                if !self.eat(Tok::Comma) {
                    break;
                }
            }
        }
        let close = self.expect(Tok::RParen, "`,` or `)`")?;
        self.end_of_stmt()?;
        Ok(Stmt::Signal {
            name,
            kind,
            args,
            span: start..close.end,
        })
    }

    fn law(&mut self) -> PResult<Option<LawAst>> {
        if self.peek() == Tok::Eq {
            let start = self.bump().start;
            let expr = self.expr()?;
            let span = start..expr.span().end;
            return Ok(Some(LawAst {
                output: None,
                expr,
                span,
            }));
        }
        if self.peek() == Tok::Colon {
            let start = self.bump().start;
            let output = self.ident("`e` or `f`, the variable the law gives")?;
            self.expect(Tok::Eq, "`=`")?;
            let expr = self.expr()?;
            let span = start..expr.span().end;
            return Ok(Some(LawAst {
                output: Some(output),
                expr,
                span,
            }));
        }
        Ok(None)
    }

    fn element_stmt(&mut self) -> PResult<Stmt> {
        let kind = self.ident("an element kind")?;
        if kind.text == "De" || kind.text == "Df" {
            let name = self.ident("a sensor name")?;
            if !self.at_keyword("on") {
                return self
                    .err_expected("`on` and the junction the sensor reads")
                    .map(|_| unreachable!());
            }
            self.bump();
            let target = self.path("a junction")?;
            let noise = if self.at_keyword("noise") {
                self.bump();
                let e = self.expr()?;
                // The unit, as for parameters, is documentation.
                if self.peek() == Tok::Unit {
                    self.bump();
                }
                Some(e)
            } else {
                None
            };
            self.end_of_stmt()?;
            return Ok(Stmt::Sensor {
                kind,
                name,
                target,
                noise,
            });
        }
        let name = self.ident("an element name")?;
        let law = self.law()?;
        let mut state = None;
        let mut initial = None;
        loop {
            if self.at_keyword("state") {
                self.bump();
                state = Some(self.ident("a state name")?);
            } else if self.at_keyword("init") {
                self.bump();
                initial = Some(self.expr()?);
            } else {
                break;
            }
        }
        self.end_of_stmt()?;
        Ok(Stmt::Element {
            kind,
            name,
            law,
            state,
            initial,
            field: None,
        })
    }

    /// `field C NAME (a, b, ...) : e_a = EXPR, e_b = EXPR [init q_a = EXPR, ...]`: a
    /// multiport C-, I- or R-field. It is read as one port element per port, named
    /// `NAME.a`, whose law may use every port's variables: its own `e_a`, `f_a`, `q_a`
    /// (`p_a` of an I-field) as the element's locals, another port's as reads of that
    /// port's state (`NAME.q_b`), effort and flow (see `Stmt::Element::field`).
    fn field_stmt(&mut self) -> PResult<Stmt> {
        let start = self.bump().start;
        let kind = self.ident("a field kind: C, I or R")?;
        let name = self.ident("a field name")?;
        self.expect(Tok::LParen, "`(` and the field's port names")?;
        let mut ports: Vec<Name> = vec![self.ident("a port name")?];
        while self.peek() == Tok::Comma {
            self.bump();
            ports.push(self.ident("a port name")?);
        }
        self.expect(Tok::RParen, "`)` after the port names")?;
        self.expect(Tok::Colon, "`:` and one law per port (`e_a = ...`)")?;
        let mut laws: Vec<(Name, Expr, Range<usize>)> = Vec::new();
        loop {
            let out = self.ident("a port variable such as `e_a` (the variable the law gives)")?;
            self.expect(Tok::Eq, "`=`")?;
            let expr = self.expr()?;
            let span = out.span.start..expr.span().end;
            laws.push((out, expr, span));
            if self.peek() == Tok::Comma {
                self.bump();
                continue;
            }
            break;
        }
        let mut inits: Vec<(Name, Expr)> = Vec::new();
        if self.at_keyword("init") {
            self.bump();
            loop {
                let v = self.ident("a port state such as `q_a`")?;
                self.expect(Tok::Eq, "`=` and the initial value")?;
                inits.push((v, self.expr()?));
                if self.peek() == Tok::Comma {
                    self.bump();
                    continue;
                }
                break;
            }
        }
        let end = inits
            .last()
            .map(|(_, e)| e.span().end)
            .unwrap_or_else(|| laws.last().map_or(start, |l| l.2.end));
        self.end_of_stmt()?;
        let whole = start..end;
        let storage_var = match kind.text.as_str() {
            "C" => Some("q"),
            "I" => Some("p"),
            "R" => None,
            _ => {
                self.problems.push(
                    Problem::error(
                        "bgfdi::unknown-element",
                        kind.span.clone(),
                        format!("unknown field kind `{}`", kind.text),
                    )
                    .label("not C, I or R")
                    .help("fields are `field C NAME (a, b) : e_a = ..., e_b = ...`, `field I ...` (laws `f_a = ...`) or `field R ...`"),
                );
                return Err(());
            }
        };
        // Each port: exactly one law, giving one of its own variables.
        let mut stmts = Vec::new();
        for port in &ports {
            if ports.iter().filter(|p| p.text == port.text).count() > 1 {
                self.problems.push(
                    Problem::error(
                        "bgfdi::duplicate",
                        port.span.clone(),
                        format!(
                            "port `{}` of field `{}` is listed twice",
                            port.text, name.text
                        ),
                    )
                    .label("duplicate port"),
                );
                return Err(());
            }
            let mine: Vec<&(Name, Expr, Range<usize>)> = laws
                .iter()
                .filter(|(o, _, _)| o.text.split_once('_').map(|x| x.1) == Some(port.text.as_str()))
                .collect();
            let Some(&(out, expr, span)) = mine.first() else {
                self.problems.push(
                    Problem::error(
                        "bgfdi::missing-law",
                        port.span.clone(),
                        format!("port `{}` of field `{}` has no law", port.text, name.text),
                    )
                    .label("no law for this port")
                    .help(match storage_var {
                        Some("q") => format!(
                            "add `e_{} = ...` (a function of the ports' displacements q_...)",
                            port.text
                        ),
                        Some(_) => format!(
                            "add `f_{} = ...` (a function of the ports' momenta p_...)",
                            port.text
                        ),
                        None => format!("add `e_{0} = ...` or `f_{0} = ...`", port.text),
                    }),
                );
                return Err(());
            };
            if mine.len() > 1 {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-law",
                        mine[1].2.clone(),
                        format!("port `{}` of field `{}` has two laws", port.text, name.text),
                    )
                    .label("second law"),
                );
                return Err(());
            }
            let var = out.text.split_once('_').map(|x| x.0).unwrap_or("");
            let allowed: &[&str] = match storage_var {
                Some("q") => &["e"],
                Some(_) => &["f"],
                None => &["e", "f"],
            };
            if !allowed.contains(&var) {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-law",
                        out.span.clone(),
                        format!("a {}-field port law cannot give `{}`", kind.text, out.text),
                    )
                    .label("wrong output variable")
                    .help(format!("write `{}_{} = ...`", allowed[0], port.text)),
                );
                return Err(());
            }
            let expr = rewrite_field_names(expr, &name.text, port, &ports, storage_var);
            let initial = inits
                .iter()
                .find(|(v, _)| {
                    Some(v.text.as_str())
                        == storage_var
                            .map(|sv| format!("{sv}_{}", port.text))
                            .as_deref()
                })
                .map(|(_, e)| e.clone());
            stmts.push(Stmt::Element {
                kind: kind.clone(),
                name: Name {
                    text: format!("{}.{}", name.text, port.text),
                    span: port.span.clone(),
                },
                law: Some(LawAst {
                    output: Some(Name {
                        text: var.to_string(),
                        span: out.span.clone(),
                    }),
                    expr,
                    span: span.clone(),
                }),
                state: storage_var.map(|sv| Name {
                    text: format!("{}.{sv}_{}", name.text, port.text),
                    span: port.span.clone(),
                }),
                initial,
                field: Some(name.clone()),
            });
        }
        for (o, _, _) in &laws {
            let p = o.text.split_once('_').map(|x| x.1).unwrap_or("");
            if !ports.iter().any(|q| q.text == p) {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-law",
                        o.span.clone(),
                        format!(
                            "`{}` is not a variable of a port of field `{}`",
                            o.text, name.text
                        ),
                    )
                    .label("unknown port")
                    .help(format!(
                        "the ports are {}",
                        ports
                            .iter()
                            .map(|q| format!("`{}`", q.text))
                            .collect::<Vec<_>>()
                            .join(", ")
                    )),
                );
                return Err(());
            }
        }
        for (v, _) in &inits {
            let ok = storage_var
                .is_some_and(|sv| ports.iter().any(|q| v.text == format!("{sv}_{}", q.text)));
            if !ok {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-init",
                        v.span.clone(),
                        format!("`{}` is not a port state of field `{}`", v.text, name.text),
                    )
                    .label("not a port state")
                    .help(match storage_var {
                        Some(sv) => format!(
                            "initial values name port states: {}",
                            ports
                                .iter()
                                .map(|q| format!("`{sv}_{}`", q.text))
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                        None => "an R-field has no state".into(),
                    }),
                );
                return Err(());
            }
        }
        Ok(Stmt::Field {
            name,
            ports: stmts,
            span: whole,
        })
    }

    fn port_stmt(&mut self) -> PResult<Stmt> {
        self.bump();
        let name = self.ident("a port name")?;
        self.expect(Tok::Eq, "`=` and the inner node the port connects to")?;
        let target = self.path("a node name")?;
        self.end_of_stmt()?;
        Ok(Stmt::Port { name, target })
    }

    fn use_stmt(&mut self) -> PResult<Stmt> {
        self.bump();
        let name = self.ident("an instance name")?;
        self.expect(Tok::Eq, "`=` and the submodel")?;
        let submodel = self.ident("a submodel name")?;
        let mut args = Vec::new();
        if self.eat(Tok::LParen) {
            if self.peek() != Tok::RParen {
                loop {
                    let a = self.ident("an argument name")?;
                    self.expect(Tok::Eq, "`=`")?;
                    let e = self.expr()?;
                    args.push((a, e));
                    if !self.eat(Tok::Comma) {
                        break;
                    }
                }
            }
            self.expect(Tok::RParen, "`,` or `)`")?;
        }
        self.end_of_stmt()?;
        Ok(Stmt::Use {
            name,
            submodel,
            args,
        })
    }

    fn bond_stmt(&mut self) -> PResult<Stmt> {
        let from = self.path("a node")?;
        self.expect(Tok::Arrow, "`->`")?;
        let mut to = vec![self.path("a node")?];
        while self.eat(Tok::Comma) {
            to.push(self.path("a node")?);
        }
        if self.peek() == Tok::Arrow {
            let t = self.cur();
            self.problems.push(
                Problem::error(
                    "bgfdi::syntax",
                    t.span(),
                    "bond chains `a -> b -> c` are not allowed",
                )
                .label("second arrow")
                .help("write one line per source node: `a -> b` then `b -> c`"),
            );
            return Err(());
        }
        self.end_of_stmt()?;
        Ok(Stmt::Bonds { from, to })
    }

    fn submodel_stmt(&mut self) -> PResult<Stmt> {
        let start = self.bump().start;
        let name = self.ident("a submodel name")?;
        let mut formals = Vec::new();
        if self.eat(Tok::LParen) {
            if self.peek() != Tok::RParen {
                loop {
                    formals.push(self.ident("an argument name")?);
                    if !self.eat(Tok::Comma) {
                        break;
                    }
                }
            }
            self.expect(Tok::RParen, "`,` or `)`")?;
        }
        let open = self.expect(Tok::LBrace, "`{` opening the submodel body")?;
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            let t = self.cur();
            self.problems.push(Problem::error(
                "bgfdi::syntax",
                t.span(),
                "blocks nested too deeply",
            ));
            return Err(());
        }
        let body = self.block(true);
        self.depth -= 1;
        if self.peek() == Tok::Eof {
            return self.unclosed(open, "submodel");
        }
        let close = self.expect(Tok::RBrace, "`}` closing the submodel")?;
        self.end_of_stmt()?;
        Ok(Stmt::Submodel {
            name,
            formals,
            body,
            span: start..close.end,
        })
    }

    fn fault_stmt(&mut self) -> PResult<Stmt> {
        self.bump();
        let name = self.ident("a fault name")?;
        if !self.at_keyword("at") {
            return self
                .err_expected("`at` and the fault time in seconds")
                .map(|_| unreachable!());
        }
        self.bump();
        let time = self.expr()?;
        let description = self.string();
        let keep = if self.at_keyword("keep") {
            self.bump();
            Some(self.ident("`energy` (states q, p unchanged) or `coenergy` (efforts of C, flows of I unchanged)")?)
        } else {
            None
        };
        let open = self.expect(Tok::LBrace, "`{` opening the list of changes")?;
        let mut changes = Vec::new();
        loop {
            while self.eat(Tok::Newline) {}
            if self.peek() == Tok::RBrace || self.peek() == Tok::Eof {
                break;
            }
            match self.fault_change() {
                Ok(c) => changes.push(c),
                Err(()) => self.recover(),
            }
        }
        if self.peek() == Tok::Eof {
            return self.unclosed(open, "fault");
        }
        self.expect(Tok::RBrace, "`}` closing the fault")?;
        self.end_of_stmt()?;
        Ok(Stmt::Fault {
            name,
            time,
            description,
            keep,
            changes,
        })
    }

    fn unclosed<T>(&mut self, open: Token, what: &str) -> PResult<T> {
        self.problems.push(
            Problem::error(
                "bgfdi::syntax",
                open.span(),
                format!("this {what} block is never closed"),
            )
            .label("`{` opened here")
            .help(format!("close the {what} with `}}` on a line of its own")),
        );
        Err(())
    }

    fn fault_change(&mut self) -> PResult<FaultStmt> {
        if self.at_keyword("law") {
            self.bump();
            let element = self.path("the element whose law changes")?;
            let law = match self.law()? {
                Some(l) => l,
                None => {
                    return self
                        .err_expected("`: e = ...` or `= value`")
                        .map(|_| unreachable!())
                }
            };
            self.end_of_stmt()?;
            return Ok(FaultStmt::Law { element, law });
        }
        if self.at_keyword("sensor") {
            self.bump();
            let sensor = self.path("a sensor name")?;
            let kind = self.ident("a sensor fault: bias, gain, drift, stuck or noise")?;
            let value = if matches!(self.peek(), Tok::Newline | Tok::RBrace | Tok::Eof) {
                None
            } else {
                Some(self.expr()?)
            };
            self.end_of_stmt()?;
            return Ok(FaultStmt::Sensor {
                sensor,
                kind,
                value,
            });
        }
        let param = self.path("a parameter, `law` or `sensor`")?;
        if self.eat(Tok::StarEq) {
            let factor = self.expr()?;
            self.end_of_stmt()?;
            return Ok(FaultStmt::Scale { param, factor });
        }
        if self.eat(Tok::Eq) {
            let value = self.expr()?;
            self.end_of_stmt()?;
            return Ok(FaultStmt::Set { param, value });
        }
        self.err_expected("`= value` or `*= factor`")
            .map(|_| unreachable!())
    }

    // ---- expressions ----

    pub fn expr(&mut self) -> PResult<Expr> {
        self.depth += 1;
        if self.depth > MAX_DEPTH {
            let t = self.cur();
            self.problems.push(
                Problem::error("bgfdi::syntax", t.span(), "expression nested too deeply")
                    .label(format!("more than {MAX_DEPTH} levels of nesting"))
                    .help(self.split_hint()),
            );
            self.depth -= 1;
            return Err(());
        }
        let r = self.cmp_expr();
        self.depth -= 1;
        r
    }

    fn cmp_expr(&mut self) -> PResult<Expr> {
        let a = self.add_expr()?;
        let op = match self.peek() {
            Tok::Lt => CmpOp::Lt,
            Tok::Le => CmpOp::Le,
            Tok::Gt => CmpOp::Gt,
            Tok::Ge => CmpOp::Ge,
            Tok::EqEq => CmpOp::Eq,
            Tok::Ne => CmpOp::Ne,
            _ => return Ok(a),
        };
        self.bump();
        let b = self.add_expr()?;
        Ok(Expr::Cmp(op, Box::new(a), Box::new(b)))
    }

    /// Count one more level of expression depth; an error past [`MAX_EXPR_DEPTH`].
    fn deeper(&mut self) -> PResult<()> {
        self.expr_depth += 1;
        if self.expr_depth > MAX_EXPR_DEPTH {
            let t = self.cur();
            self.problems.push(
                Problem::error(
                    "bgfdi::syntax",
                    t.span(),
                    "expression too long or nested too deeply",
                )
                .label(format!(
                    "more than {MAX_EXPR_DEPTH} levels of terms and nesting"
                ))
                .help(self.split_hint()),
            );
            return Err(());
        }
        Ok(())
    }

    /// How to shorten an expression past the nesting limits.
    fn split_hint(&self) -> &'static str {
        if self.in_let {
            "split this `let` into several, each using the one before (`let a1 = ...`, `let a2 = a1 * ...`)"
        } else {
            "split the expression: parts that use only parameters into `let` definitions, the rest into fewer levels (a law that reads signals, time or states cannot move those into a `let`)"
        }
    }

    fn add_expr(&mut self) -> PResult<Expr> {
        let saved = self.expr_depth;
        let r = self.add_expr_inner();
        self.expr_depth = saved;
        r
    }

    fn add_expr_inner(&mut self) -> PResult<Expr> {
        let mut a = self.mul_expr()?;
        loop {
            let op = match self.peek() {
                Tok::Plus => BinOp::Add,
                Tok::Minus => BinOp::Sub,
                _ => return Ok(a),
            };
            self.bump();
            self.deeper()?;
            let b = self.mul_expr()?;
            a = Expr::Bin(op, Box::new(a), Box::new(b));
        }
    }

    fn mul_expr(&mut self) -> PResult<Expr> {
        let saved = self.expr_depth;
        let r = self.mul_expr_inner();
        self.expr_depth = saved;
        r
    }

    fn mul_expr_inner(&mut self) -> PResult<Expr> {
        let mut a = self.unary()?;
        loop {
            let op = match self.peek() {
                Tok::Star => BinOp::Mul,
                Tok::Slash => BinOp::Div,
                _ => return Ok(a),
            };
            self.bump();
            self.deeper()?;
            let b = self.unary()?;
            a = Expr::Bin(op, Box::new(a), Box::new(b));
        }
    }

    fn unary(&mut self) -> PResult<Expr> {
        if self.peek() == Tok::Minus {
            let start = self.bump().start;
            let saved = self.expr_depth;
            if self.deeper().is_err() {
                self.expr_depth = saved;
                return Err(());
            }
            self.depth += 1;
            if self.depth > MAX_DEPTH {
                let t = self.cur();
                self.problems.push(Problem::error(
                    "bgfdi::syntax",
                    t.span(),
                    "expression nested too deeply",
                ));
                self.depth -= 1;
                return Err(());
            }
            let a = self.unary();
            self.depth -= 1;
            self.expr_depth = saved;
            let a = a?;
            let end = a.span().end;
            return Ok(Expr::Neg(Box::new(a), start..end));
        }
        let saved = self.expr_depth;
        let r = self.unary_rest();
        self.expr_depth = saved;
        r
    }

    fn unary_rest(&mut self) -> PResult<Expr> {
        if self.peek() == Tok::Plus {
            self.bump();
            self.deeper()?;
            return self.unary();
        }
        let base = self.atom()?;
        if self.eat(Tok::Caret) {
            self.deeper()?;
            let exp = self.unary()?;
            return Ok(Expr::Bin(BinOp::Pow, Box::new(base), Box::new(exp)));
        }
        Ok(base)
    }

    fn atom(&mut self) -> PResult<Expr> {
        let t = self.cur();
        match t.tok {
            Tok::Number => {
                self.bump();
                let txt = self.text(t);
                match txt.parse::<f64>() {
                    Ok(v) => Ok(Expr::Num(v, t.span())),
                    Err(_) => {
                        self.problems.push(Problem::error(
                            "bgfdi::syntax",
                            t.span(),
                            format!("`{txt}` is not a number"),
                        ));
                        Err(())
                    }
                }
            }
            Tok::Ident => {
                let name = self.path("a name")?;
                if self.peek() == Tok::LParen {
                    self.bump();
                    self.deeper()?;
                    let mut args = Vec::new();
                    if self.peek() != Tok::RParen {
                        loop {
                            args.push(self.expr()?);
                            if !self.eat(Tok::Comma) {
                                break;
                            }
                        }
                    }
                    let close = self.expect(Tok::RParen, "`,` or `)` closing the call")?;
                    let span = name.span.start..close.end;
                    return Ok(Expr::Call(name, args, span));
                }
                Ok(Expr::Name(name))
            }
            Tok::LParen => {
                self.bump();
                self.deeper()?;
                let e = self.expr()?;
                self.expect(Tok::RParen, "`)`")?;
                Ok(e)
            }
            _ => self.err_expected("an expression").map(|_| unreachable!()),
        }
    }
}

fn unescape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut it = s.chars();
    while let Some(c) = it.next() {
        if c == '\\' {
            match it.next() {
                Some('n') => out.push('\n'),
                Some('t') => out.push('\t'),
                Some(o) => out.push(o),
                None => {}
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[allow(dead_code)]
pub fn span_of(a: &Range<usize>, b: &Range<usize>) -> Range<usize> {
    a.start.min(b.start)..a.end.max(b.end)
}

/// A field port's law with the field's port variables renamed: the port's own `e_a`,
/// `f_a`, `q_a`/`p_a` become the element locals `e`, `f`, `q`/`p`; another port's state
/// becomes a read of that port element's state `FIELD.q_b`, its effort and flow reads of
/// its bond (`effort(FIELD.b)`, and the flow in the port's own power-in convention).
fn rewrite_field_names(
    expr: &Expr,
    field: &str,
    port: &Name,
    ports: &[Name],
    storage_var: Option<&str>,
) -> Expr {
    let rename = |n: &Name| -> Option<Expr> {
        let (var, p) = n.text.split_once('_')?;
        if !ports.iter().any(|q| q.text == p) {
            return None;
        }
        let own = p == port.text;
        let is_state = storage_var == Some(var);
        if !(is_state || var == "e" || var == "f") {
            return None;
        }
        let named = |text: String| Name {
            text,
            span: n.span.clone(),
        };
        Some(if own {
            Expr::Name(named(var.to_string()))
        } else if is_state {
            Expr::Name(named(format!("{field}.{var}_{p}")))
        } else {
            let f = if var == "e" { "effort" } else { FIELD_FLOW };
            Expr::Call(
                named(f.to_string()),
                vec![Expr::Name(named(format!("{field}.{p}")))],
                n.span.clone(),
            )
        })
    };
    // The parser bounds expression depth, so this recursion is bounded too.
    fn walk(e: &Expr, rename: &dyn Fn(&Name) -> Option<Expr>) -> Expr {
        match e {
            Expr::Num(..) => e.clone(),
            Expr::Name(n) => rename(n).unwrap_or_else(|| e.clone()),
            Expr::Neg(a, s) => Expr::Neg(Box::new(walk(a, rename)), s.clone()),
            Expr::Bin(op, a, b) => {
                Expr::Bin(*op, Box::new(walk(a, rename)), Box::new(walk(b, rename)))
            }
            Expr::Cmp(op, a, b) => {
                Expr::Cmp(*op, Box::new(walk(a, rename)), Box::new(walk(b, rename)))
            }
            Expr::Call(n, args, s) => Expr::Call(
                n.clone(),
                args.iter().map(|a| walk(a, rename)).collect(),
                s.clone(),
            ),
        }
    }
    walk(expr, &rename)
}

/// The internal name of a field port's flow read, in the port's own power-in convention
/// (not a name a model file can write: `#` does not lex).
pub const FIELD_FLOW: &str = "flow#port";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_elements_bonds_and_faults() {
        let src = "model m\nparam R1 = 2 [Ohm] \"r\"\nR r = R1\n1 j\nj -> r, c\nfault f at 1 { R1 *= 10\n sensor s bias 0.1 }\n";
        let (f, probs) = parse(src);
        assert!(probs.is_empty(), "{probs:?}");
        assert_eq!(f.stmts.len(), 6);
        match &f.stmts[4] {
            Stmt::Bonds { from, to } => {
                assert_eq!(from.text, "j");
                assert_eq!(to.len(), 2);
            }
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn recovers_and_reports_several_errors() {
        let (_, probs) = parse("param = 3\nR r = (1 +\n0 j\nj -> \n");
        assert!(probs.len() >= 2, "{probs:?}");
    }

    #[test]
    fn deep_nesting_is_an_error_not_a_crash() {
        let src = format!("let x = {}1{}", "(".repeat(5000), ")".repeat(5000));
        let (_, probs) = parse(&src);
        assert!(probs
            .iter()
            .any(|p| p.message.contains("nested too deeply")));
    }
}
