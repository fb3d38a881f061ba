//! Located problems of a model file, rendered in the style of rustc with `miette`.

use miette::{
    Diagnostic, LabeledSpan, MietteError, MietteSpanContents, NamedSource, SourceCode, SourceSpan,
    SpanContents,
};
use std::fmt;
use std::ops::Range;
use std::sync::Arc;

/// A source line longer than this (in bytes) is clipped in the excerpt of a problem: the
/// excerpt shows [`CLIP_WIDTH`] characters around the position, marked `…` where clipped,
/// so that an error on a 10 MB line prints a few hundred bytes, not the line.
pub const MAX_LINE_BYTES: usize = 240;
/// Characters of a clipped line shown before the first position of interest on it.
const CLIP_BEFORE: usize = 40;
/// Characters of a clipped line shown in all.
pub const CLIP_WIDTH: usize = 120;
/// A span over more lines than this is shown by its first line only.
const MAX_SPAN_LINES: usize = 8;
/// Two places of one problem further apart than this many lines are shown as two excerpts
/// (not as one excerpt with every line between them).
const MAX_GAP_LINES: usize = 12;
/// Most problems kept for one file: the rest are summed up in one last problem (a line of
/// 100,000 unknown names would otherwise print 100,000 reports).
pub const MAX_PROBLEMS: usize = 1000;
/// Most secondary places shown for one problem (a junction with 100,000 bonds would list
/// them all); the help says how many more there are.
pub const MAX_RELATED: usize = 16;
/// Longest message, label or help text, in characters (longer ones keep their beginning and
/// end): a name may be as long as its line.
pub const MAX_TEXT_CHARS: usize = 600;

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
    /// A clipped excerpt of the source, used for rendering instead of `src` when a line
    /// involved is too long, a span too tall, or the places too far apart.
    view: Option<Arc<Excerpt>>,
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
            view: None,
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

/// 1-based line and column (in characters) of byte offset `at`. A line ends at `\n`, at
/// `\r\n` and at a lone `\r`.
pub fn line_col(src: &str, at: usize) -> (usize, usize) {
    let at = floor_char_boundary(src, at.min(src.len()));
    let b = src.as_bytes();
    let breaks = |i: usize| b[i] == b'\n' || (b[i] == b'\r' && b.get(i + 1) != Some(&b'\n'));
    let line = (0..at).filter(|&i| breaks(i)).count() + 1;
    let start = (0..at).rev().find(|&i| breaks(i)).map_or(0, |i| i + 1);
    (line, src[start..at].chars().count() + 1)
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
        if let Some(v) = &self.view {
            return Some(v.as_ref() as &dyn miette::SourceCode);
        }
        self.src
            .as_ref()
            .map(|s| s.as_ref() as &dyn miette::SourceCode)
    }
    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        let (main_span, rest_spans): (Range<usize>, Vec<Range<usize>>) = match &self.view {
            Some(v) => (v.primary.clone(), v.related.clone()),
            None => (
                self.span.clone(),
                self.related.iter().map(|(s, _)| s.clone()).collect(),
            ),
        };
        let main = LabeledSpan::new_primary_with_span(
            if self.label.is_empty() {
                None
            } else {
                Some(self.label.clone())
            },
            SourceSpan::from(main_span),
        );
        let rest: Vec<LabeledSpan> = self
            .related
            .iter()
            .zip(rest_spans)
            .map(|((_, l), s)| LabeledSpan::new_with_span(Some(l.clone()), SourceSpan::from(s)))
            .collect();
        Some(Box::new(std::iter::once(main).chain(rest)))
    }
}

/// `problems` as the related diagnostics of an error that collects them (each renders
/// with its own place and caret when its source is attached, see [`crate::Model::locate`]):
/// the body of `miette::Diagnostic::related` for the library's problem-list errors.
pub fn related_problems(
    problems: &[Problem],
) -> Option<Box<dyn Iterator<Item = &dyn Diagnostic> + '_>> {
    if problems.is_empty() {
        return None;
    }
    Some(Box::new(problems.iter().map(|p| p as &dyn Diagnostic)))
}

/// All problems of one model file, sorted by position, with the source attached so that
/// each renders with its file name, line, column and caret.
#[derive(Clone, Debug)]
pub struct Diagnostics {
    pub problems: Vec<Problem>,
    source: Arc<NamedSource<String>>,
}

/// `src` with every lone carriage return (old Mac line ends) made a line feed: the same
/// length, so byte offsets stay valid, and lines are counted alike by the lexer, by
/// [`line_col`] and by the renderer. CR LF pairs are kept.
pub fn normalize_line_ends(src: &str) -> std::borrow::Cow<'_, str> {
    let b = src.as_bytes();
    let lone = |i: usize| b[i] == b'\r' && b.get(i + 1) != Some(&b'\n');
    if !(0..b.len()).any(lone) {
        return std::borrow::Cow::Borrowed(src);
    }
    let mut out = b.to_vec();
    for (i, c) in out.iter_mut().enumerate() {
        if *c == b'\r' && b.get(i + 1) != Some(&b'\n') {
            *c = b'\n';
        }
    }
    // Only ASCII bytes were replaced by ASCII bytes.
    std::borrow::Cow::Owned(String::from_utf8(out).expect("still UTF-8"))
}

impl Diagnostics {
    /// Attach `problems` to the source they were found in.
    pub fn new(name: &str, src: &str, mut problems: Vec<Problem>) -> Diagnostics {
        let src = normalize_line_ends(src);
        let src: &str = &src;
        let source = Arc::new(NamedSource::new(name, src.to_string()).with_language("bgfdi"));
        problems.sort_by_key(|p| (p.span.start, p.span.end));
        if problems.len() > MAX_PROBLEMS {
            let rest = problems.split_off(MAX_PROBLEMS - 1);
            let errors = rest
                .iter()
                .filter(|p| p.severity == Severity::Error)
                .count();
            let at = rest[0].span.clone();
            let msg = format!(
                "{} more problem(s) ({errors} error(s)) from here on are not shown",
                rest.len()
            );
            let p = if errors > 0 {
                Problem::error("bgfdi::too-many-problems", at, msg)
            } else {
                Problem::warning("bgfdi::too-many-problems", at, msg)
            };
            problems.push(p.label("the next problem").help(format!(
                "at most {MAX_PROBLEMS} problems are reported for one file: fix these and check again"
            )));
        }
        let mut lines: Option<LineIndex> = None;
        // A span past the end, inside a character or reversed (made by any caller) is
        // brought inside the source: the renderer panics or fails on such spans.
        let fix = |r: &Range<usize>| {
            let a = floor_char_boundary(src, r.start.min(src.len()));
            let b = floor_char_boundary(src, r.end.min(src.len())).max(a);
            a..b
        };
        for p in &mut problems {
            if p.related.len() > MAX_RELATED {
                let more = p.related.len() - MAX_RELATED;
                p.related.truncate(MAX_RELATED);
                let note = format!("({more} more place(s) not shown)");
                p.help = Some(match p.help.take() {
                    Some(h) => format!("{h} {note}"),
                    None => note,
                });
            }
            p.span = fix(&p.span);
            for (r, _) in &mut p.related {
                *r = fix(r);
            }
            p.message = clip_text(&p.message, MAX_TEXT_CHARS);
            p.label = clip_text(&p.label, MAX_TEXT_CHARS);
            p.help = p.help.as_deref().map(|h| clip_text(h, MAX_TEXT_CHARS));
            for (_, l) in &mut p.related {
                *l = clip_text(l, MAX_TEXT_CHARS);
            }
            p.src = Some(source.clone());
            let idx = lines.get_or_insert_with(|| LineIndex::new(src));
            p.view = Excerpt::build(name, src, idx, p).map(Arc::new);
        }
        Diagnostics { problems, source }
    }

    /// An empty set (no problem).
    pub fn empty(name: &str, src: &str) -> Diagnostics {
        Diagnostics::new(name, src, Vec::new())
    }

    /// The source text the spans point into (line ends as the lexer saw them: a lone
    /// carriage return made a line feed).
    pub fn source_text(&self) -> &str {
        self.source.inner()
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
        let idx = LineIndex::new(src);
        let mut out = String::new();
        for p in &self.problems {
            let (l, c) = idx.line_col(src, p.span.start);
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

/// Reported with `miette` (`miette::Report::new(diagnostics)`), every problem renders
/// located, as the CLI prints them.
impl Diagnostic for Diagnostics {
    fn code<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        Some(Box::new("bgfdi::model"))
    }
    fn severity(&self) -> Option<miette::Severity> {
        Some(if self.has_errors() {
            miette::Severity::Error
        } else {
            miette::Severity::Warning
        })
    }
    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn Diagnostic> + 'a>> {
        related_problems(&self.problems)
    }
}

/// `s` itself when it has at most `max` characters, else its beginning and its end around
/// ` … `.
fn clip_text(s: &str, max: usize) -> String {
    if s.len() <= max || s.chars().count() <= max {
        return s.to_string();
    }
    let head: String = s.chars().take(max * 2 / 3).collect();
    let tail_n = max / 3;
    let n = s.chars().count();
    let tail: String = s.chars().skip(n - tail_n).collect();
    format!("{head} … {tail}")
}

/// Byte offsets of the starts of the lines of a source.
struct LineIndex {
    starts: Vec<usize>,
    /// The last column computed: (line, byte offset, 0-based column), so that columns of
    /// increasing offsets on one long line cost the characters between them only.
    last: std::cell::Cell<(usize, usize, usize)>,
}

impl LineIndex {
    fn new(src: &str) -> LineIndex {
        let mut starts = vec![0];
        starts.extend(
            src.bytes()
                .enumerate()
                .filter(|(_, b)| *b == b'\n')
                .map(|(i, _)| i + 1),
        );
        LineIndex {
            starts,
            last: std::cell::Cell::new((0, 0, 0)),
        }
    }
    fn n_lines(&self) -> usize {
        self.starts.len()
    }
    /// 0-based line of byte offset `at`.
    fn line_of(&self, at: usize) -> usize {
        self.starts.partition_point(|&s| s <= at).saturating_sub(1)
    }
    /// Start and end (without the line end, `\n` or `\r\n`) of line `l`.
    fn bounds(&self, src: &str, l: usize) -> (usize, usize) {
        let a = self.starts[l];
        let mut b = self.starts.get(l + 1).map_or(src.len(), |&s| s - 1);
        if b > a && src.as_bytes()[b - 1] == b'\r' {
            b -= 1;
        }
        (a, b.max(a))
    }
    /// 1-based line and column (in characters), as [`line_col`].
    fn line_col(&self, src: &str, at: usize) -> (usize, usize) {
        let at = floor_char_boundary(src, at.min(src.len()));
        let l = self.line_of(at);
        let (ll, lo, lc) = self.last.get();
        let col = if ll == l && lo <= at && lo >= self.starts[l] {
            lc + src[lo..at].chars().count()
        } else {
            src[self.starts[l]..at].chars().count()
        };
        self.last.set((l, at, col));
        (l + 1, col + 1)
    }
}

/// One line of an excerpt: real line `line`, whose bytes `real` are shown at synthetic
/// offset `at` (after a `…` when clipped on the left).
#[derive(Debug)]
struct ExLine {
    line: usize,
    real: Range<usize>,
    /// Start of the line in the synthetic text (its `…` if clipped on the left).
    start: usize,
    /// Where the shown bytes begin in the synthetic text.
    at: usize,
    /// End of the line in the synthetic text (after its `…` if clipped on the right, before
    /// the line feed).
    end: usize,
}

/// A clipped excerpt of a source for one problem: the lines around its places, each at
/// most [`CLIP_WIDTH`] characters, grouped into segments of consecutive lines; a
/// [`SourceCode`] that reports the real file name, line numbers and columns.
#[derive(Debug)]
struct Excerpt {
    name: String,
    text: String,
    lines: Vec<ExLine>,
    /// Ranges of `lines` that are consecutive real lines.
    segments: Vec<Range<usize>>,
    /// Real 0-based column (in characters) of each mapped synthetic span start, by span.
    columns: Vec<(usize, usize)>,
    primary: Range<usize>,
    related: Vec<Range<usize>>,
}

impl Excerpt {
    /// The excerpt of problem `p`, or `None` where the whole source renders within bounds.
    fn build(name: &str, src: &str, idx: &LineIndex, p: &Problem) -> Option<Excerpt> {
        let clamp = |r: &Range<usize>| {
            let a = floor_char_boundary(src, r.start.min(src.len()));
            let b = floor_char_boundary(src, r.end.min(src.len())).max(a);
            a..b
        };
        let mut spans: Vec<Range<usize>> = std::iter::once(&p.span)
            .chain(p.related.iter().map(|(s, _)| s))
            .map(clamp)
            .collect();
        let mut needed = false;
        let mut ranges: Vec<(usize, usize)> = Vec::new();
        for s in &mut spans {
            let l0 = idx.line_of(s.start);
            let mut l1 = idx.line_of(if s.end > s.start { s.end - 1 } else { s.start });
            if l1 - l0 > MAX_SPAN_LINES {
                needed = true;
                s.end = idx.bounds(src, l0).1.max(s.start);
                l1 = l0;
            }
            ranges.push((l0.saturating_sub(1), (l1 + 1).min(idx.n_lines() - 1)));
        }
        ranges.sort_unstable();
        let mut merged: Vec<(usize, usize)> = Vec::new();
        for (a, b) in ranges {
            match merged.last_mut() {
                Some(last) if a <= last.1 + 1 => last.1 = last.1.max(b),
                _ => merged.push((a, b)),
            }
        }
        needed |= merged.windows(2).any(|w| w[1].0 - w[0].1 > MAX_GAP_LINES);
        needed |= merged.iter().any(|&(a, b)| {
            (a..=b).any(|l| {
                let (s, e) = idx.bounds(src, l);
                e - s > MAX_LINE_BYTES
            })
        });
        if !needed {
            return None;
        }
        let mut text = String::new();
        let mut lines = Vec::new();
        let mut segments = Vec::new();
        for &(a, b) in &merged {
            let first = lines.len();
            for l in a..=b {
                if !text.is_empty() {
                    text.push('\n');
                }
                let (ls, le) = idx.bounds(src, l);
                let (ws, we) = if le - ls <= MAX_LINE_BYTES {
                    (ls, le)
                } else {
                    // The first place of interest on this line, else its start.
                    let focus = spans
                        .iter()
                        .flat_map(|s| [s.start, s.end])
                        .filter(|&o| o >= ls && o <= le)
                        .min()
                        .unwrap_or(ls);
                    let ws = src[ls..focus]
                        .char_indices()
                        .rev()
                        .nth(CLIP_BEFORE - 1)
                        .map_or(ls, |(i, _)| ls + i);
                    let we = src[ws..le]
                        .char_indices()
                        .nth(CLIP_WIDTH)
                        .map_or(le, |(i, _)| ws + i);
                    (ws, we)
                };
                let start = text.len();
                if ws > ls {
                    text.push('…');
                }
                let at = text.len();
                text.push_str(&src[ws..we]);
                if we < le {
                    text.push('…');
                }
                lines.push(ExLine {
                    line: l,
                    real: ws..we,
                    start,
                    at,
                    end: text.len(),
                });
            }
            segments.push(first..lines.len());
        }
        let map = |o: usize| -> usize {
            let l = idx.line_of(o);
            match lines.iter().find(|x| x.line == l) {
                Some(x) if o < x.real.start => x.start,
                Some(x) if o > x.real.end => x.end,
                Some(x) => x.at + (o - x.real.start),
                // Not shown (cannot happen: every span's lines are in the excerpt).
                None => text.len(),
            }
        };
        let mut columns = Vec::new();
        let mapped: Vec<Range<usize>> = spans
            .iter()
            .map(|s| {
                let a = map(s.start);
                let b = map(s.end).max(a);
                let (_, col) = idx.line_col(src, s.start);
                columns.push((a, col - 1));
                a..b
            })
            .collect();
        Some(Excerpt {
            name: name.to_string(),
            text,
            lines,
            segments,
            columns,
            primary: mapped[0].clone(),
            related: mapped[1..].to_vec(),
        })
    }

    /// Index into `lines` of the line holding synthetic offset `o`.
    fn line_at(&self, o: usize) -> Option<usize> {
        self.lines.iter().position(|x| o >= x.start && o <= x.end)
    }
}

impl SourceCode for Excerpt {
    fn read_span<'a>(
        &'a self,
        span: &SourceSpan,
        before: usize,
        after: usize,
    ) -> Result<Box<dyn SpanContents<'a> + 'a>, MietteError> {
        let a = span.offset();
        let b = a + span.len();
        let i0 = self.line_at(a).ok_or(MietteError::OutOfBounds)?;
        let i1 = self
            .line_at(if b > a { b - 1 } else { a })
            .ok_or(MietteError::OutOfBounds)?;
        let seg = self
            .segments
            .iter()
            .find(|s| s.contains(&i0))
            .ok_or(MietteError::OutOfBounds)?;
        // Places in two segments (far apart in the file) are never shown as one.
        if !seg.contains(&i1) {
            return Err(MietteError::OutOfBounds);
        }
        let first = i0.saturating_sub(before).max(seg.start);
        let last = (i1 + after).min(seg.end - 1);
        let start = self.lines[first].start;
        let end = if last + 1 < self.lines.len() {
            self.lines[last].end + 1
        } else {
            self.lines[last].end
        };
        let column = if before == 0 {
            self.columns
                .iter()
                .find(|(o, _)| *o == a)
                .map(|c| c.1)
                .unwrap_or(a - self.lines[i0].start)
        } else {
            0
        };
        Ok(Box::new(
            MietteSpanContents::new_named(
                self.name.clone(),
                &self.text.as_bytes()[start..end],
                SourceSpan::from(start..end),
                self.lines[first].line,
                column,
                last - first + 1,
            )
            .with_language("bgfdi"),
        ))
    }
}
