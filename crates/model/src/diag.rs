//! Located problems of a model file, rendered in the style of rustc with `miette`.

use miette::{Diagnostic, LabeledSpan, NamedSource, SourceSpan};
use std::fmt;
use std::sync::Arc;

/// How bad a problem is. Errors stop the pipeline; warnings are printed and kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Warning,
    Error,
}

/// One problem: a message, where it is, what the caret says, and how to fix it.
#[derive(Clone, Debug)]
pub struct Problem {
    /// Stable identifier, e.g. `bgfdi::unknown-name`.
    pub code: &'static str,
    pub severity: Severity,
    pub message: String,
    /// Byte range in the source.
    pub span: std::ops::Range<usize>,
    /// Text printed under the caret.
    pub label: String,
    pub help: Option<String>,
    /// Further places involved (e.g. the first definition of a duplicate name).
    pub related: Vec<(std::ops::Range<usize>, String)>,
    src: Option<Arc<NamedSource<String>>>,
}

impl Problem {
    /// A new error.
    pub fn error(
        code: &'static str,
        span: std::ops::Range<usize>,
        message: impl Into<String>,
    ) -> Problem {
        Problem {
            code,
            severity: Severity::Error,
            message: message.into(),
            span,
            label: String::new(),
            help: None,
            related: Vec::new(),
            src: None,
        }
    }

    /// A new warning.
    pub fn warning(
        code: &'static str,
        span: std::ops::Range<usize>,
        message: impl Into<String>,
    ) -> Problem {
        Problem {
            severity: Severity::Warning,
            ..Problem::error(code, span, message)
        }
    }

    /// Set the caret label.
    pub fn label(mut self, l: impl Into<String>) -> Problem {
        self.label = l.into();
        self
    }

    /// Set the help line.
    pub fn help(mut self, h: impl Into<String>) -> Problem {
        self.help = Some(h.into());
        self
    }

    /// Add a secondary location.
    pub fn also(mut self, span: std::ops::Range<usize>, l: impl Into<String>) -> Problem {
        self.related.push((span, l.into()));
        self
    }

    /// 1-based line and column of the start of the span in `src`.
    pub fn line_col(&self, src: &str) -> (usize, usize) {
        line_col(src, self.span.start)
    }
}

/// 1-based line and column (in characters) of byte offset `at`.
pub fn line_col(src: &str, at: usize) -> (usize, usize) {
    let at = at.min(src.len());
    let before = &src[..floor_char_boundary(src, at)];
    let line = before.matches('\n').count() + 1;
    let col = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    (line, col)
}

fn floor_char_boundary(s: &str, mut i: usize) -> usize {
    while i > 0 && !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Problem {}

impl Diagnostic for Problem {
    fn code<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        Some(Box::new(self.code))
    }
    fn severity(&self) -> Option<miette::Severity> {
        Some(match self.severity {
            Severity::Error => miette::Severity::Error,
            Severity::Warning => miette::Severity::Warning,
        })
    }
    fn help<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        self.help
            .as_ref()
            .map(|h| Box::new(h) as Box<dyn fmt::Display>)
    }
    fn source_code(&self) -> Option<&dyn miette::SourceCode> {
        self.src
            .as_ref()
            .map(|s| s.as_ref() as &dyn miette::SourceCode)
    }
    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        let main = LabeledSpan::new_primary_with_span(
            if self.label.is_empty() {
                None
            } else {
                Some(self.label.clone())
            },
            SourceSpan::from(self.span.clone()),
        );
        let rest = self
            .related
            .iter()
            .map(|(s, l)| LabeledSpan::new_with_span(Some(l.clone()), SourceSpan::from(s.clone())));
        Some(Box::new(std::iter::once(main).chain(rest)))
    }
}

/// All problems of one model file, sorted by position, with the source attached so that
/// each renders with its file name, line, column and caret.
#[derive(Clone, Debug)]
pub struct Diagnostics {
    pub problems: Vec<Problem>,
    source: Arc<NamedSource<String>>,
}

impl Diagnostics {
    /// Attach `problems` to the source they were found in.
    pub fn new(name: &str, src: &str, mut problems: Vec<Problem>) -> Diagnostics {
        let source = Arc::new(NamedSource::new(name, src.to_string()).with_language("bgfdi"));
        problems.sort_by_key(|p| (p.span.start, p.span.end));
        for p in &mut problems {
            p.src = Some(source.clone());
        }
        Diagnostics { problems, source }
    }

    /// An empty set (no problem).
    pub fn empty(name: &str, src: &str) -> Diagnostics {
        Diagnostics::new(name, src, Vec::new())
    }

    /// True when at least one problem is an error.
    pub fn has_errors(&self) -> bool {
        self.problems.iter().any(|p| p.severity == Severity::Error)
    }

    /// Number of errors.
    pub fn error_count(&self) -> usize {
        self.problems
            .iter()
            .filter(|p| p.severity == Severity::Error)
            .count()
    }

    /// The file name given when parsing.
    pub fn file_name(&self) -> &str {
        self.source.name()
    }

    /// Render every problem as text without colours (for files, logs and snapshot tests),
    /// in the rustc style: `file:line:column`, the source line, a caret, a help line.
    pub fn render_plain(&self) -> String {
        let handler =
            miette::GraphicalReportHandler::new_themed(miette::GraphicalTheme::unicode_nocolor())
                .with_width(100)
                .with_links(false);
        let mut out = String::new();
        for p in &self.problems {
            let _ = handler.render_report(&mut out, p);
            out.push('\n');
        }
        out
    }

    /// One line per problem: `file:line:col: severity[code]: message` (grep-friendly).
    pub fn render_short(&self) -> String {
        let src = self.source.inner();
        let mut out = String::new();
        for p in &self.problems {
            let (l, c) = p.line_col(src);
            let sev = match p.severity {
                Severity::Error => "error",
                Severity::Warning => "warning",
            };
            out.push_str(&format!(
                "{}:{}:{}: {}[{}]: {}\n",
                self.file_name(),
                l,
                c,
                sev,
                p.code,
                p.message
            ));
        }
        out
    }
}

impl fmt::Display for Diagnostics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} problem(s) in {}",
            self.problems.len(),
            self.file_name()
        )
    }
}

impl std::error::Error for Diagnostics {}
