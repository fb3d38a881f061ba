//! Tokens of the model language (lexed with `logos`).

use crate::diag::Problem;
use logos::Logos;
use std::ops::Range;

#[derive(Logos, Clone, Copy, Debug, PartialEq, Eq)]
#[logos(skip r"[ \t\r\f]+")]
#[logos(skip r"#[^\n]*")]
pub enum Tok {
    #[token("\n")]
    Newline,
    #[regex(r"[A-Za-z_][A-Za-z0-9_]*")]
    Ident,
    #[regex(r"[0-9]+(\.[0-9]*)?([eE][+-]?[0-9]+)?")]
    #[regex(r"\.[0-9]+([eE][+-]?[0-9]+)?")]
    Number,
    #[regex(r#""([^"\\\n]|\\.)*""#)]
    Str,
    #[regex(r"\[[^\]\n]*\]")]
    Unit,
    #[token("->")]
    Arrow,
    #[token("*=")]
    StarEq,
    #[token("==")]
    EqEq,
    #[token("!=")]
    Ne,
    #[token("<=")]
    Le,
    #[token(">=")]
    Ge,
    #[token("<")]
    Lt,
    #[token(">")]
    Gt,
    #[token("=")]
    Eq,
    #[token(":")]
    Colon,
    #[token(",")]
    Comma,
    #[token(".")]
    Dot,
    #[token(";")]
    Semi,
    #[token("(")]
    LParen,
    #[token(")")]
    RParen,
    #[token("{")]
    LBrace,
    #[token("}")]
    RBrace,
    #[token("+")]
    Plus,
    #[token("-")]
    Minus,
    #[token("*")]
    Star,
    #[token("/")]
    Slash,
    #[token("^")]
    Caret,
    /// `+-`: a parameter's uncertainty (`param R = 1.5 [Ohm] +- 15%`). One token, so that
    /// `1 +- 0.2` is never read as `1 + (-0.2)`.
    #[token("+-")]
    PlusMinus,
    #[token("%")]
    Percent,
    /// End of input (added by the lexer).
    Eof,
}

impl Tok {
    /// How the token is described in "expected ..." messages.
    pub fn describe(self) -> &'static str {
        match self {
            Tok::Newline => "end of line",
            Tok::Ident => "a name",
            Tok::Number => "a number",
            Tok::Str => "a string",
            Tok::Unit => "a unit in brackets",
            Tok::PlusMinus => "`+-`",
            Tok::Percent => "`%`",
            Tok::Arrow => "`->`",
            Tok::StarEq => "`*=`",
            Tok::EqEq => "`==`",
            Tok::Ne => "`!=`",
            Tok::Le => "`<=`",
            Tok::Ge => "`>=`",
            Tok::Lt => "`<`",
            Tok::Gt => "`>`",
            Tok::Eq => "`=`",
            Tok::Colon => "`:`",
            Tok::Comma => "`,`",
            Tok::Dot => "`.`",
            Tok::Semi => "`;`",
            Tok::LParen => "`(`",
            Tok::RParen => "`)`",
            Tok::LBrace => "`{`",
            Tok::RBrace => "`}`",
            Tok::Plus => "`+`",
            Tok::Minus => "`-`",
            Tok::Star => "`*`",
            Tok::Slash => "`/`",
            Tok::Caret => "`^`",
            Tok::Eof => "end of file",
        }
    }
}

/// A token with its byte range.
#[derive(Clone, Copy, Debug)]
pub struct Token {
    pub tok: Tok,
    pub start: usize,
    pub end: usize,
}

impl Token {
    pub fn span(&self) -> Range<usize> {
        self.start..self.end
    }
}

/// Lex `src`. Newlines inside parentheses are dropped (expressions and argument lists may
/// span lines); `;` is turned into a newline. Problems are reported for stray characters
/// and unterminated strings; lexing always continues.
pub fn lex(src: &str, problems: &mut Vec<Problem>) -> Vec<Token> {
    let mut out = Vec::new();
    let mut depth = 0i32;
    let mut lx = Tok::lexer(src);
    while let Some(r) = lx.next() {
        let span = lx.span();
        match r {
            Ok(mut tok) => {
                match tok {
                    Tok::LParen => depth += 1,
                    Tok::RParen => depth = (depth - 1).max(0),
                    Tok::LBrace | Tok::RBrace => depth = 0,
                    Tok::Semi => tok = Tok::Newline,
                    _ => {}
                }
                if tok == Tok::Newline && depth > 0 {
                    continue;
                }
                out.push(Token {
                    tok,
                    start: span.start,
                    end: span.end,
                });
            }
            Err(()) => {
                // A run of stray characters is one problem, not one per character.
                if let Some(last) = problems.last_mut() {
                    if last.code == "bgfdi::syntax"
                        && last.span.end == span.start
                        && last.message.starts_with("unexpected character")
                    {
                        last.span.end = span.end;
                        last.message = format!(
                            "unexpected characters `{}`",
                            src[last.span.clone()].escape_debug()
                        );
                        continue;
                    }
                }
                let text = &src[span.clone()];
                let p = if text.starts_with('"') {
                    Problem::error("bgfdi::syntax", span, "unterminated string")
                        .label("this string has no closing quote on its line")
                        .help("close the string with `\"` before the end of the line")
                } else if text.starts_with('[') {
                    Problem::error("bgfdi::syntax", span, "unterminated unit")
                        .label("this unit has no closing `]` on its line")
                        .help("write units in brackets, e.g. `param R = 1.5 [Ohm]`")
                } else {
                    Problem::error(
                        "bgfdi::syntax",
                        span,
                        format!("unexpected character `{}`", text.escape_debug()),
                    )
                    .label("not part of the model language")
                    .help("comments start with `#`; names use letters, digits and `_`")
                };
                problems.push(p);
            }
        }
    }
    out.push(Token {
        tok: Tok::Eof,
        start: src.len(),
        end: src.len(),
    });
    out
}
