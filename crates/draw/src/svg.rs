//! Standalone SVG drawing of a causal bond graph.
//!
//! # Layout
//!
//! The drawing uses its own layered layout, not a general graph-layout engine, because bond
//! graphs have a shape that a simple scheme draws well:
//!
//! * **Backbone and attachments.** Junctions and two-ports (and any one-port that is not
//!   hanging off one of them) form the *backbone*. Every one-port bonded to a backbone node
//!   (Se, R, C, I, ...) is an *attachment* of that node, drawn in a small fan around it: sources
//!   to the left or right when that side is free, the others in a row above or below.
//!   Sensors hang off their junction the same way (preferably above).
//! * **Columns.** The backbone is cut into *parts*: connected pieces of one submodel
//!   instance. Parts get consecutive column ranges (so a submodel instance is a contiguous
//!   block and its rounded frame does not overlap another's); nested instances stay together.
//!   Within a part, a node's column is its breadth-first distance from where the power
//!   enters the part (the first source for the first part).
//! * **Tracks (rows).** On the breadth-first spanning tree, every node continues the track of
//!   its parent if it is the child that reaches furthest to the right (the main power path
//!   stays on one horizontal line); the other children start branches on the nearest free
//!   track below (first fit over a few tracks, else a new one).
//! * **Coordinates.** Column positions come from the widest cell (node plus its attachments)
//!   of each column, track positions from a per-column skyline, so cells never overlap.
//!
//! Every step is linear or `O(n log n)` in the size of the graph, so the same layout is used
//! for every size (a 100,000-element model draws in well under a second); there is no
//! separate fall-back layout. Very long chains give very wide drawings: the layout does not
//! fold rows.
//!
//! The output is deterministic: the same model and causality give the same bytes.

use crate::node_label;
use bgfdi_model::{Kind, Model, SensorKind};
use bgfdi_structure::Causality;
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt::Write as _;

/// Font size of element labels.
const FONT: f64 = 12.0;
/// Font size of junction digits (bold).
const JUNCTION_FONT: f64 = 15.0;
/// Half height of a text label box.
const LABEL_HH: f64 = 8.5;
/// Length of the visible bond between a backbone node and an attachment.
const LEAD: f64 = 44.0;
/// Horizontal gap between labels in a row of attachments.
const ROW_GAP: f64 = 14.0;
/// Gap between a side attachment and the rows above/below.
const SIDE_GAP: f64 = 24.0;
/// Padding of a cell (node plus attachments).
const CELL_PAD: f64 = 8.0;
/// Horizontal gap between the cells of consecutive columns.
const COL_GAP: f64 = 34.0;
/// Extra horizontal gap where a new submodel part starts.
const PART_GAP: f64 = 30.0;
/// Minimum distance between consecutive columns.
const MIN_COL_STEP: f64 = 120.0;
/// Vertical gap between cells of consecutive tracks.
const TRACK_GAP: f64 = 36.0;
/// Nominal column and track steps, to judge the direction of backbone bonds before the
/// coordinates are known.
const NOMINAL_DX: f64 = 200.0;
const NOMINAL_DY: f64 = 150.0;
/// How many tracks below its parent a branch looks for room before opening a new track.
const TRACK_SEARCH: usize = 8;
/// Clearance between a bond's end and the label box it points at.
const CLIP_PAD: f64 = 3.0;
/// Margin around the drawing.
const MARGIN: f64 = 20.0;
/// Height reserved for the title.
const TITLE_H: f64 = 44.0;

const INK: &str = "#1f2328";
const SIGNAL: &str = "#1f6feb";
const INVERTED: &str = "#c2410c";
const MUTED: &str = "#6e7781";

#[derive(Clone, Copy, Debug)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    const EMPTY: Rect = Rect {
        x0: f64::INFINITY,
        y0: f64::INFINITY,
        x1: f64::NEG_INFINITY,
        y1: f64::NEG_INFINITY,
    };

    fn around(cx: f64, cy: f64, hw: f64, hh: f64) -> Rect {
        Rect {
            x0: cx - hw,
            y0: cy - hh,
            x1: cx + hw,
            y1: cy + hh,
        }
    }

    fn union(self, o: Rect) -> Rect {
        Rect {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }

    fn pad(self, p: f64) -> Rect {
        Rect {
            x0: self.x0 - p,
            y0: self.y0 - p,
            x1: self.x1 + p,
            y1: self.y1 + p,
        }
    }

    fn is_empty(&self) -> bool {
        self.x0 > self.x1 || self.y0 > self.y1
    }
}

/// Advance widths of Helvetica (per 1000 em) for ASCII; a little wider fonts are covered by
/// a safety factor.
fn char_width(ch: char) -> f64 {
    match ch {
        ' ' | 'f' | 't' | 'I' | '.' | ':' | ',' | ';' | '!' | '/' | '\\' | '[' | ']' => 278.0,
        'i' | 'j' | 'l' | '\'' | '|' => 222.0,
        'r' | '-' | '(' | ')' | '`' => 333.0,
        'c' | 'k' | 's' | 'v' | 'x' | 'y' | 'z' | 'J' | '*' | '"' => 500.0,
        'm' | 'M' => 833.0,
        'w' | '%' => 722.0,
        'W' => 944.0,
        'C' | 'D' | 'H' | 'N' | 'R' | 'U' | '&' => 722.0,
        'G' | 'O' | 'Q' => 778.0,
        'F' | 'T' | 'Z' => 611.0,
        'A' | 'B' | 'E' | 'K' | 'P' | 'S' | 'V' | 'X' | 'Y' | '+' | '<' | '>' | '=' => 667.0,
        'L' => 556.0,
        c if c.is_ascii_alphanumeric() || c == '_' || c == '#' || c == '$' || c == '?' => 556.0,
        c if c.is_ascii() => 556.0,
        _ => 1000.0,
    }
}

/// Estimated width of `s` set at `size` px.
fn text_width(s: &str, size: f64, bold: bool) -> f64 {
    let w: f64 = s.chars().map(char_width).sum();
    w * size / 1000.0 * if bold { 1.18 } else { 1.1 }
}

/// XML escape of text and attribute values.
fn xml(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            // Characters not allowed in XML 1.0.
            c if (c as u32) < 0x20 && c != '\t' && c != '\n' && c != '\r' => out.push('\u{fffd}'),
            c => out.push(c),
        }
    }
    out
}

/// A number for an attribute: one decimal, no `-0.0`.
fn num(v: f64) -> String {
    let v = if v.is_finite() { v } else { 0.0 };
    let s = format!("{v:.1}");
    if s == "-0.0" {
        "0.0".to_string()
    } else {
        s
    }
}

fn sensor_label(model: &Model, k: usize, inverted: bool) -> String {
    let sen = &model.sensors[k];
    let kind = match (sen.kind, inverted) {
        (SensorKind::De, false) => "De",
        (SensorKind::Df, false) => "Df",
        (SensorKind::De, true) => "SSe",
        (SensorKind::Df, true) => "SSf",
    };
    format!("{kind}:{}", sen.name)
}

/// Half width and half height of the label box of an element.
fn node_half(model: &Model, id: usize) -> (f64, f64) {
    let kind = model.elements[id].kind;
    let label = node_label(model, id);
    if kind.is_junction() {
        (text_width(&label, JUNCTION_FONT, true) / 2.0 + 3.0, 10.0)
    } else {
        (text_width(&label, FONT, false) / 2.0 + 3.0, LABEL_HH)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Item {
    Element(usize),
    Sensor(usize),
}

/// Where everything goes (coordinates before the final shift into the view box).
struct Layout {
    pos: Vec<(f64, f64)>,
    half: Vec<(f64, f64)>,
    sensor_pos: Vec<Option<(f64, f64)>>,
    sensor_half: Vec<(f64, f64)>,
    /// Perpendicular offset of each bond (parallel bonds between the same two nodes).
    bond_offset: Vec<f64>,
    /// Submodel instance frames, by instance path.
    groups: BTreeMap<String, Rect>,
    bbox: Rect,
}

const NONE: usize = usize::MAX;

fn layout(model: &Model, inverted: &BTreeSet<usize>) -> Layout {
    let n = model.elements.len();
    let bb = backbone(model);
    let half: Vec<(f64, f64)> = (0..n).map(|e| node_half(model, e)).collect();
    let mut cols = columns(model, &bb);
    let tracks = tracks(model, &cols);
    let sensor_half = sensor_halves(model, inverted);
    let fans = fans(model, &bb, &cols, &tracks, &half, &sensor_half);
    let xs = column_xs(&mut cols, &fans.cell);
    let ys = track_ys(&cols, &tracks, &fans.cell, xs.len());
    let pos = positions(model, &bb.host, &cols, &tracks, &xs, &ys, &fans.elem_off);
    let sensor_pos = sensor_positions(model, &pos, &fans);
    let bond_offset = bond_offsets(model);
    let (groups, bbox) = frames(model, &pos, &half, &sensor_pos, &sensor_half);

    Layout {
        pos,
        half,
        sensor_pos,
        sensor_half,
        bond_offset,
        groups,
        bbox,
    }
}

/// The backbone of the drawing and the one-ports attached to it (see the module
/// documentation).
struct Backbone {
    /// The backbone node each attachment hangs off; `None` for backbone nodes.
    host: Vec<Option<usize>>,
    /// Whether each element is on the backbone.
    backbone: Vec<bool>,
    /// The attachments of each backbone node, by element id.
    attach: Vec<Vec<usize>>,
    /// The backbone neighbours of each backbone node, sorted, without duplicates.
    badj: Vec<Vec<usize>>,
}

/// Splits the elements into the backbone and its attachments, and collects the bonds
/// between backbone nodes, which are all the later phases walk.
///
/// One-ports with a single bond to another node are attachments of that node, unless
/// that node is itself such a one-port (two one-ports bonded together).
fn backbone(model: &Model) -> Backbone {
    let n = model.elements.len();

    // Adjacency over the bonds with valid ends: (bond, other end).
    let mut adj: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    for (b, bond) in model.bonds.iter().enumerate() {
        if bond.from < n && bond.to < n {
            adj[bond.from].push((b, bond.to));
            if bond.to != bond.from {
                adj[bond.to].push((b, bond.from));
            }
        }
    }

    let cand: Vec<Option<usize>> = (0..n)
        .map(|e| {
            let el = &model.elements[e];
            if el.kind.is_one_port() && adj[e].len() == 1 && adj[e][0].1 != e {
                Some(adj[e][0].1)
            } else {
                None
            }
        })
        .collect();
    let host: Vec<Option<usize>> = (0..n)
        .map(|e| match cand[e] {
            Some(o) if cand[o].is_none() => Some(o),
            _ => None,
        })
        .collect();
    let backbone: Vec<bool> = host.iter().map(|h| h.is_none()).collect();
    let mut attach: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (e, h) in host.iter().enumerate() {
        if let Some(h) = *h {
            attach[h].push(e);
        }
    }
    let mut badj: Vec<Vec<usize>> = vec![Vec::new(); n];
    for e in 0..n {
        if backbone[e] {
            for &(_, o) in &adj[e] {
                if o != e && backbone[o] {
                    badj[e].push(o);
                }
            }
            badj[e].sort_unstable();
            badj[e].dedup();
        }
    }
    Backbone {
        host,
        backbone,
        attach,
        badj,
    }
}

/// The columns of the backbone nodes and the breadth-first spanning forest they come from.
struct Columns {
    /// Column of each backbone node.
    col: Vec<usize>,
    /// Parent of each backbone node in the spanning forest; `NONE` for roots.
    parent: Vec<usize>,
    /// The backbone nodes in the order they were placed, component after component.
    order: Vec<usize>,
    /// The range of `order` that holds each connected component of the backbone.
    comps: Vec<(usize, usize)>,
    /// Whether a column starts a new part (and gets the extra `PART_GAP`).
    boundary: Vec<bool>,
}

/// Per-node working state of the column phase, shared by all components.
struct ColumnScratch {
    /// Component index of each backbone node found so far.
    comp_of: Vec<usize>,
    /// Part index (within the current component) of each of its nodes.
    part_of: Vec<usize>,
    /// Whether a node has been placed in a column.
    placed: Vec<bool>,
    /// Breadth-first depth of a node within its part.
    depth: Vec<usize>,
}

/// One connected component of the backbone, cut into parts, ready to be placed.
struct Component {
    /// Index of the component in `Columns::comps`.
    index: usize,
    /// The node where the power enters (see `power_entry`).
    start: usize,
    /// The parts, each sorted by element id.
    parts: Vec<Vec<usize>>,
    /// The parts in the order they take the columns (see `part_order`).
    sorted: Vec<usize>,
}

/// Gives every backbone node its column: the components one after the other, each cut
/// into parts that take consecutive column ranges, so that an instance's frame does not
/// overlap another's.
fn columns(model: &Model, bb: &Backbone) -> Columns {
    let n = model.elements.len();
    let mut cols = Columns {
        col: vec![0usize; n],
        parent: vec![NONE; n],
        order: Vec::new(),
        comps: Vec::new(),
        boundary: Vec::new(),
    };
    let mut scratch = ColumnScratch {
        comp_of: vec![NONE; n],
        part_of: vec![NONE; n],
        placed: vec![false; n],
        depth: vec![0usize; n],
    };

    for s in 0..n {
        if !bb.backbone[s] || scratch.comp_of[s] != NONE {
            continue;
        }
        let ci = cols.comps.len();
        let nodes = component(&bb.badj, s, ci, &mut scratch.comp_of);
        let start = power_entry(model, &bb.attach, &nodes);
        let parts = split_parts(model, &bb.badj, &nodes, &mut scratch.part_of);
        let sorted = part_order(model, &bb.badj, &parts, &scratch.part_of, start);
        let comp = Component {
            index: ci,
            start,
            parts,
            sorted,
        };
        let begin = cols.order.len();
        place_parts(model, &bb.badj, &comp, &mut scratch, &mut cols);
        cols.comps.push((begin, cols.order.len()));
        // Part ids are per component: clear them for the next one.
        for &v in &nodes {
            scratch.part_of[v] = NONE;
        }
    }
    cols
}

/// The backbone component of `s`, found breadth first, sorted by element id; its nodes
/// are marked with component index `ci` in `comp_of`.
fn component(badj: &[Vec<usize>], s: usize, ci: usize, comp_of: &mut [usize]) -> Vec<usize> {
    let mut nodes = vec![s];
    comp_of[s] = ci;
    let mut k = 0;
    while k < nodes.len() {
        let v = nodes[k];
        k += 1;
        for &u in &badj[v] {
            if comp_of[u] == NONE {
                comp_of[u] = ci;
                nodes.push(u);
            }
        }
    }
    nodes.sort_unstable();
    nodes
}

/// Where the power enters a component: the node carrying the first source (by element
/// id), itself or as an attachment, else the first node. The columns count from there.
fn power_entry(model: &Model, attach: &[Vec<usize>], nodes: &[usize]) -> usize {
    let mut start = nodes[0];
    let mut best = usize::MAX;
    for &v in nodes {
        if model.elements[v].kind.is_source() && v < best {
            best = v;
            start = v;
        }
        for &a in &attach[v] {
            if model.elements[a].kind.is_source() && a < best {
                best = a;
                start = v;
            }
        }
    }
    start
}

/// Cuts a component into parts: connected pieces within one subsystem, each sorted by
/// element id, so that every submodel instance can be given a contiguous block of
/// columns. Marks each node with its part index in `part_of`.
fn split_parts(
    model: &Model,
    badj: &[Vec<usize>],
    nodes: &[usize],
    part_of: &mut [usize],
) -> Vec<Vec<usize>> {
    let mut parts: Vec<Vec<usize>> = Vec::new();
    for &v in nodes {
        if part_of[v] != NONE {
            continue;
        }
        let pi = parts.len();
        let sub = &model.elements[v].subsystem;
        let mut pn = vec![v];
        part_of[v] = pi;
        let mut k = 0;
        while k < pn.len() {
            let w = pn[k];
            k += 1;
            for &u in &badj[w] {
                if part_of[u] == NONE && model.elements[u].subsystem == *sub {
                    part_of[u] = pi;
                    pn.push(u);
                }
            }
        }
        pn.sort_unstable();
        parts.push(pn);
    }
    parts
}

/// The order in which a component's parts take the columns: breadth first from the part
/// of `start`, then grouped by the first discovery of each prefix of their instance path,
/// so that nested instances stay together.
fn part_order(
    model: &Model,
    badj: &[Vec<usize>],
    parts: &[Vec<usize>],
    part_of: &[usize],
    start: usize,
) -> Vec<usize> {
    // Discover parts breadth first from the start's part.
    let mut disc = vec![NONE; parts.len()];
    let mut pq = VecDeque::new();
    let mut nd = 0;
    disc[part_of[start]] = nd;
    nd += 1;
    pq.push_back(part_of[start]);
    while let Some(p) = pq.pop_front() {
        for &v in &parts[p] {
            for &u in &badj[v] {
                let q = part_of[u];
                if disc[q] == NONE {
                    disc[q] = nd;
                    nd += 1;
                    pq.push_back(q);
                }
            }
        }
    }
    // Keep nested instances together: sort by the first discovery of each prefix.
    let mut by_disc: Vec<usize> = (0..parts.len()).collect();
    by_disc.sort_by_key(|&p| disc[p]);
    let mut first: BTreeMap<&str, usize> = BTreeMap::new();
    let mut keys: Vec<Vec<usize>> = vec![Vec::new(); parts.len()];
    for &p in &by_disc {
        let path = model.elements[parts[p][0]].subsystem.as_str();
        let mut key = Vec::new();
        if !path.is_empty() {
            for (i, ch) in path.char_indices() {
                if ch == '.' {
                    key.push(*first.entry(&path[..i]).or_insert(disc[p]));
                }
            }
            key.push(*first.entry(path).or_insert(disc[p]));
        }
        key.push(disc[p]);
        keys[p] = key;
    }
    let mut sorted: Vec<usize> = (0..parts.len()).collect();
    sorted.sort_by(|&a, &b| keys[a].cmp(&keys[b]));
    sorted
}

/// Places the parts of a component in consecutive column ranges, in their sorted order,
/// and marks the columns where the subsystem changes as part boundaries.
fn place_parts(
    model: &Model,
    badj: &[Vec<usize>],
    comp: &Component,
    scratch: &mut ColumnScratch,
    cols: &mut Columns,
) {
    let mut offset = 0usize;
    let mut prev_sub: Option<&str> = None;
    for &p in &comp.sorted {
        let sub = model.elements[comp.parts[p][0]].subsystem.as_str();
        let width = place_part(badj, comp, p, offset, scratch, cols);
        if cols.boundary.len() < offset + width {
            cols.boundary.resize(offset + width, false);
        }
        if prev_sub.is_some_and(|ps| ps != sub) {
            cols.boundary[offset] = true;
        }
        prev_sub = Some(sub);
        offset += width;
    }
}

/// Places part `p` in the columns from `offset` on, breadth first from its entries (its
/// nodes bonded to an already placed node, each a child of the rightmost such
/// neighbour), or from its root when it has none, so that a node's column is its distance
/// from where the power enters. Returns the number of columns the part takes.
fn place_part(
    badj: &[Vec<usize>],
    comp: &Component,
    p: usize,
    offset: usize,
    scratch: &mut ColumnScratch,
    cols: &mut Columns,
) -> usize {
    let ColumnScratch {
        comp_of,
        part_of,
        placed,
        depth,
    } = scratch;
    let mut queue = VecDeque::new();
    for &v in &comp.parts[p] {
        let mut best: Option<usize> = None;
        for &u in &badj[v] {
            if placed[u] {
                match best {
                    Some(b) if cols.col[b] >= cols.col[u] => {}
                    _ => best = Some(u),
                }
            }
        }
        if let Some(u) = best {
            cols.parent[v] = u;
            depth[v] = 0;
            queue.push_back(v);
        }
    }
    if queue.is_empty() {
        let root = if part_of[comp.start] == p {
            comp.start
        } else {
            comp.parts[p][0]
        };
        depth[root] = 0;
        queue.push_back(root);
    }
    let mut seen: Vec<usize> = queue.iter().copied().collect();
    for &v in &seen {
        placed[v] = true;
    }
    let mut width = 0;
    while let Some(v) = queue.pop_front() {
        width = width.max(depth[v] + 1);
        for &u in &badj[v] {
            if !placed[u] && part_of[u] == p && comp_of[u] == comp.index {
                placed[u] = true;
                cols.parent[u] = v;
                depth[u] = depth[v] + 1;
                seen.push(u);
                queue.push_back(u);
            }
        }
    }
    for &v in &seen {
        cols.col[v] = offset + depth[v];
    }
    cols.order.extend_from_slice(&seen);
    width
}

/// The tracks (rows) of the backbone nodes.
struct Tracks {
    /// Track of each backbone node.
    track: Vec<usize>,
    /// The child of each node that continues its track; `NONE` for leaves.
    heavy: Vec<usize>,
    /// Number of tracks.
    ntracks: usize,
    /// The first track of each component.
    comp_first_track: BTreeSet<usize>,
}

/// Gives every backbone node its track: each node continues the track of its parent if it
/// is the heavy child, the other children open branches on the nearest free track below.
/// Every component starts below all tracks of the previous ones.
fn tracks(model: &Model, cols: &Columns) -> Tracks {
    let n = model.elements.len();
    let children = children(model, cols);
    let (heavy, heavy_end) = heavy_children(model, cols, &children);
    let mut track = vec![NONE; n];
    let mut occupied: Vec<BTreeMap<usize, usize>> = Vec::new();
    let mut comp_first_track: BTreeSet<usize> = BTreeSet::new();
    for &(begin, end) in &cols.comps {
        let base = occupied.len();
        comp_first_track.insert(base);
        for &v in &cols.order[begin..end] {
            if track[v] == NONE {
                track[v] = claim_track(&mut occupied, base, cols.col[v], heavy_end[v]);
            }
            for &u in &children[v] {
                if u == heavy[v] {
                    track[u] = track[v];
                } else {
                    track[u] =
                        claim_track(&mut occupied, track[v] + 1, cols.col[v] + 1, heavy_end[u]);
                }
            }
        }
    }
    Tracks {
        track,
        heavy,
        ntracks: occupied.len(),
        comp_first_track,
    }
}

/// The children of every node in the spanning forest, in placement order.
fn children(model: &Model, cols: &Columns) -> Vec<Vec<usize>> {
    let n = model.elements.len();
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &v in &cols.order {
        if cols.parent[v] != NONE {
            children[cols.parent[v]].push(v);
        }
    }
    children
}

/// The heavy child of every node, the one that reaches furthest to the right (on a tie,
/// one in the node's own subsystem, else the first), so that the main power path stays
/// on one track; and the column where each node's heavy path ends. Returns
/// `(heavy, heavy_end)`.
fn heavy_children(
    model: &Model,
    cols: &Columns,
    children: &[Vec<usize>],
) -> (Vec<usize>, Vec<usize>) {
    let n = model.elements.len();
    let mut reach = cols.col.clone();
    let mut heavy = vec![NONE; n];
    let mut heavy_end = cols.col.clone();
    for &v in cols.order.iter().rev() {
        let mut best: Option<usize> = None;
        for &u in &children[v] {
            reach[v] = reach[v].max(reach[u]);
            let better = match best {
                None => true,
                Some(b) => {
                    let same_u = model.elements[u].subsystem == model.elements[v].subsystem;
                    let same_b = model.elements[b].subsystem == model.elements[v].subsystem;
                    (reach[u], same_u) > (reach[b], same_b)
                }
            };
            if better {
                best = Some(u);
            }
        }
        if let Some(h) = best {
            heavy[v] = h;
            heavy_end[v] = heavy_end[h];
        }
    }
    (heavy, heavy_end)
}

/// Whether columns `lo..=hi`, with one column of clearance on either side, are free on a
/// track whose occupied spans are `occ` (first column to last column).
fn track_free(occ: &BTreeMap<usize, usize>, lo: usize, hi: usize) -> bool {
    let lo = lo.saturating_sub(1);
    let hi = hi + 1;
    match occ.range(..=hi).next_back() {
        Some((_, &end)) => end < lo,
        None => true,
    }
}

/// Claims columns `lo..=hi` on the first free track among the `TRACK_SEARCH` tracks from
/// `from` on (first fit), else on a new track (at `from` or below the last one). Returns
/// the track.
fn claim_track(
    occupied: &mut Vec<BTreeMap<usize, usize>>,
    from: usize,
    lo: usize,
    hi: usize,
) -> usize {
    let mut t = from;
    while t < occupied.len() && t < from + TRACK_SEARCH {
        if track_free(&occupied[t], lo, hi) {
            occupied[t].insert(lo, hi);
            return t;
        }
        t += 1;
    }
    let t = occupied.len().max(from);
    occupied.resize(t + 1, BTreeMap::new());
    occupied[t].insert(lo, hi);
    t
}

/// Half sizes of the label boxes of the sensors (their labels depend on whether they are
/// inverted into sources).
fn sensor_halves(model: &Model, inverted: &BTreeSet<usize>) -> Vec<(f64, f64)> {
    (0..model.sensors.len())
        .map(|k| {
            (
                text_width(&sensor_label(model, k, inverted.contains(&k)), FONT, false) / 2.0 + 3.0,
                LABEL_HH,
            )
        })
        .collect()
}

/// The fans of attachments and sensors around the backbone nodes.
struct Fans {
    /// The node each sensor hangs off (the host of its junction, if it is an attachment);
    /// `NONE` for a sensor on a missing junction.
    sensor_host: Vec<usize>,
    /// Offset of each attachment from its host.
    elem_off: Vec<(f64, f64)>,
    /// Offset of each sensor from its host.
    sensor_off: Vec<(f64, f64)>,
    /// The cell of each backbone node (node plus fan, padded), relative to its centre.
    cell: Vec<Rect>,
}

/// Lays out the fan of attachments and sensors around every backbone node, relative to
/// the node, on the sides its backbone bonds leave free; the cells it gives size the
/// columns and tracks.
fn fans(
    model: &Model,
    bb: &Backbone,
    cols: &Columns,
    tracks: &Tracks,
    half: &[(f64, f64)],
    sensor_half: &[(f64, f64)],
) -> Fans {
    let n = model.elements.len();
    let mut sensors_at: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut sensor_host = vec![NONE; model.sensors.len()];
    for (k, sen) in model.sensors.iter().enumerate() {
        let j = sen.junction;
        if j >= n {
            continue;
        }
        let h = bb.host[j].unwrap_or(j);
        sensor_host[k] = h;
        sensors_at[h].push(k);
    }
    let item_half = |it: Item| match it {
        Item::Element(e) => half[e],
        Item::Sensor(k) => sensor_half[k],
    };

    let mut elem_off = vec![(0.0f64, 0.0f64); n];
    let mut sensor_off = vec![(0.0f64, 0.0f64); model.sensors.len()];
    let mut cell = vec![Rect::EMPTY; n];
    for v in 0..n {
        if !bb.backbone[v] {
            continue;
        }
        let sides = free_sides(v, &bb.badj, &cols.col, &tracks.track);
        let fan = deal_fan(model, &bb.attach[v], &sensors_at[v], sides);
        cell[v] = place_fan(&fan, half[v], item_half, &mut elem_off, &mut sensor_off);
    }
    Fans {
        sensor_host,
        elem_off,
        sensor_off,
        cell,
    }
}

/// Which sides of a backbone node are free for its attachments.
#[derive(Clone, Copy)]
struct Sides {
    w_free: bool,
    e_free: bool,
    top_free: bool,
    bottom_free: bool,
}

/// Which sides of backbone node `v` its backbone bonds leave free, judged from their
/// direction on the nominal grid (the coordinates are not known yet).
fn free_sides(v: usize, badj: &[Vec<usize>], col: &[usize], track: &[usize]) -> Sides {
    let (mut w_free, mut e_free, mut top_free, mut bottom_free) = (true, true, true, true);
    let (mut up, mut down) = (false, false);
    for &u in &badj[v] {
        up |= track[u] < track[v];
        down |= track[u] > track[v];
        let dx = (col[u] as f64 - col[v] as f64) * NOMINAL_DX;
        let dy = (track[u] as f64 - track[v] as f64) * NOMINAL_DY;
        if dx < 0.0 && dy.abs() < -dx * 1.19 {
            w_free = false;
        }
        if dx > 0.0 && dy.abs() < dx * 1.19 {
            e_free = false;
        }
        if dy < 0.0 && dx.abs() < -dy * 0.58 {
            top_free = false;
        }
        if dy > 0.0 && dx.abs() < dy * 0.58 {
            bottom_free = false;
        }
    }
    if !top_free && !bottom_free {
        top_free = true;
        bottom_free = true;
    }
    // A branch hanging below its parent keeps its attachments below, out of the way of
    // the bond that comes down to it.
    if up && !down && bottom_free {
        top_free = false;
    }
    Sides {
        w_free,
        e_free,
        top_free,
        bottom_free,
    }
}

/// The attachments and sensors of a backbone node, by the side they are drawn on.
struct Fan {
    west: Option<Item>,
    east: Option<Item>,
    top: Vec<Item>,
    bottom: Vec<Item>,
}

/// Deals the attachments (`ones`) and sensors of a backbone node to its sides: sources to
/// the left or right when that side is free, the others to the rows above and below,
/// balanced (to a free left or right side once both rows are used); sensors go to the
/// rows, preferably above.
fn deal_fan(model: &Model, ones: &[usize], sensors: &[usize], sides: Sides) -> Fan {
    let Sides {
        w_free,
        e_free,
        top_free,
        bottom_free,
    } = sides;
    let mut west: Option<Item> = None;
    let mut east: Option<Item> = None;
    let mut top: Vec<Item> = Vec::new();
    let mut bottom: Vec<Item> = Vec::new();
    let row = |top: &mut Vec<Item>, bottom: &mut Vec<Item>, it: Item, prefer_top: bool| {
        let to_top = if !bottom_free {
            true
        } else if !top_free {
            false
        } else if prefer_top {
            top.len() <= bottom.len() + 1
        } else {
            top.len() <= bottom.len()
        };
        if to_top {
            top.push(it)
        } else {
            bottom.push(it)
        }
    };
    let mut ones: Vec<usize> = ones.to_vec();
    ones.sort_by_key(|&e| !model.elements[e].kind.is_source()); // stable: sources first
    for e in ones {
        let it = Item::Element(e);
        if model.elements[e].kind.is_source() {
            if w_free && west.is_none() {
                west = Some(it);
            } else if e_free && east.is_none() {
                east = Some(it);
            } else {
                row(&mut top, &mut bottom, it, false);
            }
        } else if !top.is_empty() && !bottom.is_empty() && e_free && east.is_none() {
            east = Some(it);
        } else if !top.is_empty() && !bottom.is_empty() && w_free && west.is_none() {
            west = Some(it);
        } else {
            row(&mut top, &mut bottom, it, false);
        }
    }
    for &k in sensors {
        row(&mut top, &mut bottom, Item::Sensor(k), true);
    }
    Fan {
        west,
        east,
        top,
        bottom,
    }
}

/// Places a fan around its node (half sizes `(hw, hh)`, centred at the origin): the rows
/// centred above and below, one bond `LEAD` away, the side items beyond both the node and
/// the rows. Writes the offsets to `elem_off` and `sensor_off` and returns the node's
/// cell, padded.
fn place_fan(
    fan: &Fan,
    (hw, hh): (f64, f64),
    item_half: impl Fn(Item) -> (f64, f64),
    elem_off: &mut [(f64, f64)],
    sensor_off: &mut [(f64, f64)],
) -> Rect {
    let mut rect = Rect::around(0.0, 0.0, hw, hh);
    let mut set = |it: Item, x: f64, y: f64, rect: &mut Rect| {
        let (iw, ih) = item_half(it);
        *rect = rect.union(Rect::around(x, y, iw, ih));
        match it {
            Item::Element(e) => elem_off[e] = (x, y),
            Item::Sensor(k) => sensor_off[k] = (x, y),
        }
    };
    let mut rows_x0: f64 = 0.0;
    let mut rows_x1: f64 = 0.0;
    for (items, sign) in [(&fan.top, -1.0), (&fan.bottom, 1.0)] {
        if items.is_empty() {
            continue;
        }
        let total: f64 = items.iter().map(|&it| 2.0 * item_half(it).0).sum::<f64>()
            + ROW_GAP * (items.len() - 1) as f64;
        let mut x = -total / 2.0;
        rows_x0 = rows_x0.min(x);
        rows_x1 = rows_x1.max(x + total);
        for &it in items.iter() {
            let (iw, ih) = item_half(it);
            let y = sign * (hh + LEAD + ih);
            set(it, x + iw, y, &mut rect);
            x += 2.0 * iw + ROW_GAP;
        }
    }
    if let Some(it) = fan.west {
        let (iw, _) = item_half(it);
        let x = (-(hw + LEAD + iw)).min(rows_x0 - SIDE_GAP - iw);
        set(it, x, 0.0, &mut rect);
    }
    if let Some(it) = fan.east {
        let (iw, _) = item_half(it);
        let x = (hw + LEAD + iw).max(rows_x1 + SIDE_GAP + iw);
        set(it, x, 0.0, &mut rect);
    }
    rect.pad(CELL_PAD)
}

/// The x of every column: each column is as wide as its widest cell and keeps `COL_GAP`
/// (plus `PART_GAP` where a new part starts) from the previous one, at least
/// `MIN_COL_STEP` apart. Pads `boundary` to the number of columns.
fn column_xs(cols: &mut Columns, cell: &[Rect]) -> Vec<f64> {
    let ncols = cols
        .order
        .iter()
        .map(|&v| cols.col[v] + 1)
        .max()
        .unwrap_or(0);
    cols.boundary.resize(ncols, false);
    let mut left = vec![0.0f64; ncols];
    let mut right = vec![0.0f64; ncols];
    for &v in &cols.order {
        left[cols.col[v]] = left[cols.col[v]].max(-cell[v].x0);
        right[cols.col[v]] = right[cols.col[v]].max(cell[v].x1);
    }
    let mut xs = vec![0.0f64; ncols];
    for c in 0..ncols {
        xs[c] = if c == 0 {
            left[0]
        } else {
            let gap = COL_GAP + if cols.boundary[c] { PART_GAP } else { 0.0 };
            xs[c - 1] + (right[c - 1] + left[c] + gap).max(MIN_COL_STEP)
        };
    }
    xs
}

/// The y of every track, from a per-column skyline: a track sits just below everything
/// already placed in the columns its cells (and the heavy bonds that skip columns) take,
/// and every component starts below all of the previous ones.
fn track_ys(cols: &Columns, tracks: &Tracks, cell: &[Rect], ncols: usize) -> Vec<f64> {
    let ntracks = tracks.ntracks;
    let mut on_track: Vec<Vec<usize>> = vec![Vec::new(); ntracks];
    let mut spans: Vec<Vec<(usize, usize)>> = vec![Vec::new(); ntracks];
    for &v in &cols.order {
        on_track[tracks.track[v]].push(v);
        let h = tracks.heavy[v];
        if h != NONE && cols.col[h] > cols.col[v] + 1 {
            spans[tracks.track[v]].push((cols.col[v] + 1, cols.col[h] - 1));
        }
    }
    let mut floor = vec![0.0f64; ncols];
    let mut global_max: f64 = 0.0;
    let mut base: f64 = 0.0;
    let mut ys = vec![0.0f64; ntracks];
    for t in 0..ntracks {
        if t > 0 && tracks.comp_first_track.contains(&t) {
            base = global_max;
        }
        let mut y = f64::NEG_INFINITY;
        for &v in &on_track[t] {
            y = y.max(floor[cols.col[v]].max(base) - cell[v].y0);
        }
        for &(a, b) in &spans[t] {
            for f in &floor[a..=b] {
                y = y.max(f.max(base) + 4.0);
            }
        }
        if !y.is_finite() {
            y = base;
        }
        ys[t] = y;
        for &v in &on_track[t] {
            let f = y + cell[v].y1 + TRACK_GAP;
            floor[cols.col[v]] = floor[cols.col[v]].max(f);
            global_max = global_max.max(f);
        }
        for &(a, b) in &spans[t] {
            for f in &mut floor[a..=b] {
                *f = f.max(y + 4.0 + TRACK_GAP);
            }
        }
    }
    ys
}

/// The positions of all elements: backbone nodes at their column and track, attachments
/// at their offset from their host.
fn positions(
    model: &Model,
    host: &[Option<usize>],
    cols: &Columns,
    tracks: &Tracks,
    xs: &[f64],
    ys: &[f64],
    elem_off: &[(f64, f64)],
) -> Vec<(f64, f64)> {
    let n = model.elements.len();
    let mut pos = vec![(0.0f64, 0.0f64); n];
    for &v in &cols.order {
        pos[v] = (xs[cols.col[v]], ys[tracks.track[v]]);
    }
    for e in 0..n {
        if let Some(h) = host[e] {
            pos[e] = (pos[h].0 + elem_off[e].0, pos[h].1 + elem_off[e].1);
        }
    }
    pos
}

/// The positions of the sensors, at their offset from their host; a sensor on a missing
/// junction has none (and is not drawn).
fn sensor_positions(model: &Model, pos: &[(f64, f64)], fans: &Fans) -> Vec<Option<(f64, f64)>> {
    (0..model.sensors.len())
        .map(|k| {
            let h = fans.sensor_host[k];
            (h != NONE).then(|| {
                (
                    pos[h].0 + fans.sensor_off[k].0,
                    pos[h].1 + fans.sensor_off[k].1,
                )
            })
        })
        .collect()
}

/// The perpendicular offset of every bond: parallel bonds between the same two nodes are
/// spread 9 px apart, so that each stays visible.
fn bond_offsets(model: &Model) -> Vec<f64> {
    let n = model.elements.len();
    let mut bond_offset = vec![0.0f64; model.bonds.len()];
    let mut pairs: BTreeMap<(usize, usize), Vec<usize>> = BTreeMap::new();
    for (b, bond) in model.bonds.iter().enumerate() {
        if bond.from < n && bond.to < n && bond.from != bond.to {
            pairs
                .entry((bond.from.min(bond.to), bond.from.max(bond.to)))
                .or_default()
                .push(b);
        }
    }
    for bs in pairs.values() {
        if bs.len() > 1 {
            for (i, &b) in bs.iter().enumerate() {
                // Offsets are measured on the left of the direction from the lower id.
                let o = (i as f64 - (bs.len() - 1) as f64 / 2.0) * 9.0;
                bond_offset[b] = o;
            }
        }
    }
    bond_offset
}

/// The frames of the submodel instances, by instance path, and the bounding box of the
/// drawing (labels and frames; a unit box when there is nothing to draw). Returns
/// `(groups, bbox)`.
fn frames(
    model: &Model,
    pos: &[(f64, f64)],
    half: &[(f64, f64)],
    sensor_pos: &[Option<(f64, f64)>],
    sensor_half: &[(f64, f64)],
) -> (BTreeMap<String, Rect>, Rect) {
    let n = model.elements.len();
    let mut bbox = Rect::EMPTY;
    let mut groups: BTreeMap<String, Rect> = BTreeMap::new();
    for e in 0..n {
        let r = Rect::around(pos[e].0, pos[e].1, half[e].0, half[e].1);
        bbox = bbox.union(r);
        add_group(&model.elements[e].subsystem, r, &mut groups);
    }
    for (k, p) in sensor_pos.iter().enumerate() {
        if let Some((x, y)) = *p {
            let r = Rect::around(x, y, sensor_half[k].0, sensor_half[k].1);
            bbox = bbox.union(r);
            add_group(&model.sensors[k].subsystem, r, &mut groups);
        }
    }
    pad_frames(&mut groups, &mut bbox);
    if bbox.is_empty() {
        bbox = Rect::around(0.0, 0.0, 1.0, 1.0);
    }
    (groups, bbox)
}

/// Pads the frames around what they hold, outer instances more than those nested in them
/// (so nested frames stay apart), with room for the label on top and at least as wide
/// as the label; grows `bbox` to hold them.
fn pad_frames(groups: &mut BTreeMap<String, Rect>, bbox: &mut Rect) {
    // Frames of outer instances get more padding than those nested in them.
    let depth_of = |g: &str| g.matches('.').count();
    let mut inner_depth: BTreeMap<String, usize> = BTreeMap::new();
    for g in groups.keys() {
        let d = depth_of(g);
        for (i, ch) in g.char_indices() {
            if ch == '.' {
                let e = inner_depth.entry(g[..i].to_string()).or_insert(0);
                *e = (*e).max(d);
            }
        }
    }
    for (g, r) in groups.iter_mut() {
        if r.is_empty() {
            continue;
        }
        let d = depth_of(g);
        let extra = inner_depth
            .get(g)
            .map(|&i| i.saturating_sub(d))
            .unwrap_or(0) as f64
            * 12.0;
        let p = 10.0 + extra;
        let label_w = text_width(group_label(g), 11.0, false) + 16.0;
        *r = Rect {
            x0: r.x0 - p,
            y0: r.y0 - p - 14.0,
            x1: (r.x1 + p).max(r.x0 - p + label_w),
            y1: r.y1 + p,
        };
        *bbox = bbox.union(*r);
    }
}

/// Name shown on the frame of an instance: the last component of its path (nested frames
/// sit inside their parent's).
fn group_label(path: &str) -> &str {
    path.rsplit('.').next().unwrap_or(path)
}

/// Grow the frame of instance `sub` and of every instance it is nested in by `r`.
fn add_group(sub: &str, r: Rect, groups: &mut BTreeMap<String, Rect>) {
    if sub.is_empty() {
        return;
    }
    for (i, ch) in sub.char_indices() {
        if ch == '.' {
            let g = groups.entry(sub[..i].to_string()).or_insert(Rect::EMPTY);
            *g = g.union(r);
        }
    }
    let g = groups.entry(sub.to_string()).or_insert(Rect::EMPTY);
    *g = g.union(r);
}

fn unit(dx: f64, dy: f64) -> (f64, f64) {
    let l = (dx * dx + dy * dy).sqrt();
    if l > 1e-9 && l.is_finite() {
        (dx / l, dy / l)
    } else {
        (1.0, 0.0)
    }
}

/// Distance from the centre of a box of half sizes `(hw, hh)` to its border along `d`.
fn clip(hw: f64, hh: f64, d: (f64, f64)) -> f64 {
    let tx = if d.0.abs() > 1e-9 {
        (hw + CLIP_PAD) / d.0.abs()
    } else {
        f64::INFINITY
    };
    let ty = if d.1.abs() > 1e-9 {
        (hh + CLIP_PAD) / d.1.abs()
    } else {
        f64::INFINITY
    };
    let t = tx.min(ty);
    if t.is_finite() {
        t
    } else {
        0.0
    }
}

/// Segment between two label boxes, clipped at their borders.
fn segment(
    a: (f64, f64),
    ah: (f64, f64),
    b: (f64, f64),
    bh: (f64, f64),
) -> ((f64, f64), (f64, f64), (f64, f64)) {
    let d = unit(b.0 - a.0, b.1 - a.1);
    let ta = clip(ah.0, ah.1, d);
    let tb = clip(bh.0, bh.1, d);
    let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
    if len - ta - tb < 4.0 {
        // Boxes (nearly) touch: draw a short bond centred between them.
        let m = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
        return (
            (m.0 - 2.0 * d.0, m.1 - 2.0 * d.1),
            (m.0 + 2.0 * d.0, m.1 + 2.0 * d.1),
            d,
        );
    }
    (
        (a.0 + ta * d.0, a.1 + ta * d.1),
        (b.0 - tb * d.0, b.1 - tb * d.1),
        d,
    )
}

/// A standalone SVG of the causal bond graph.
///
/// Nodes are drawn as text (`Se:supply`, `I:winding`, bold `0`/`1` for junctions); each
/// bond is a line with its power half-arrow (one barb, class `halfarrow`) at the end the
/// power flows to and its causal stroke (class `stroke`) across the end that receives
/// effort. Sensors (`Df:i_m`, `De:...`) hang off their junction by a dashed signal line with
/// an arrowhead pointing at the sensor; sensors inverted into sources for the Diagnostic Bond
/// Graph (`SSf:i_m`, `SSe:...`) point at the junction. Submodel instances are framed in light
/// rounded rectangles with their instance name. Bonds carry their number in small grey
/// type. See the module documentation for the layout.
///
/// ```
/// let src = "param R = 1\nparam C = 1\nSe U = 1\nR r = R\nC c = C\n1 j\nU -> j\nj -> r, c\nDf i on j\n";
/// let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
/// let c = bgfdi_structure::assign_causality(&model, &Default::default());
/// let text = bgfdi_draw::svg(&model, &c);
/// assert!(text.starts_with("<svg") && text.ends_with("</svg>\n"));
/// assert_eq!(text.matches("class=\"stroke\"").count(), 3);
/// ```
pub fn svg(model: &Model, c: &Causality) -> String {
    let inverted: BTreeSet<usize> = c.inverted.values().flatten().map(|s| s.index()).collect();
    let lay = layout(model, &inverted);

    // Shift everything into a view box starting at the origin, below the title.
    let title_w = text_width(&model.name, 16.0, true)
        + model
            .description
            .as_deref()
            .map(|d| 14.0 + text_width(d, 12.0, false))
            .unwrap_or(0.0);
    let ox = MARGIN - lay.bbox.x0;
    let oy = MARGIN + TITLE_H - lay.bbox.y0;
    let width = (lay.bbox.x1 - lay.bbox.x0 + 2.0 * MARGIN)
        .max(title_w + 2.0 * MARGIN)
        .ceil();
    let height = (lay.bbox.y1 - lay.bbox.y0 + 2.0 * MARGIN + TITLE_H).ceil();
    let p = |(x, y): (f64, f64)| (x + ox, y + oy);

    let mut s = String::with_capacity(1024 + 600 * (model.elements.len() + model.bonds.len()));
    write_header(&mut s, model, width, height);
    write_groups(&mut s, &lay, p);
    write_bonds(&mut s, model, c, &lay, p);
    write_signals(&mut s, model, &inverted, &lay, p);
    write_labels(&mut s, model, &inverted, &lay, p);
    s.push_str("</svg>\n");
    s
}

/// Writes the `<svg>` element's opening tag, the document title, the white background
/// and the visible title (the model's name and description).
fn write_header(s: &mut String, model: &Model, width: f64, height: f64) {
    let title = xml(&model.name);
    let desc = model.description.as_deref().map(xml);
    let _ = writeln!(
        s,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"Helvetica, Arial, sans-serif\" font-size=\"12\">",
        w = num(width),
        h = num(height)
    );
    let _ = writeln!(s, "<title>{title}</title>");
    let _ = writeln!(
        s,
        "<rect x=\"0\" y=\"0\" width=\"{}\" height=\"{}\" fill=\"#ffffff\"/>",
        num(width),
        num(height)
    );
    let _ = write!(
        s,
        "<g class=\"title\"><text x=\"{}\" y=\"{}\" font-size=\"16\" font-weight=\"bold\" fill=\"{INK}\">{title}</text>",
        num(MARGIN),
        num(MARGIN + 14.0)
    );
    if let Some(d) = &desc {
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" font-size=\"12\" fill=\"{MUTED}\">{d}</text>",
            num(MARGIN + text_width(&model.name, 16.0, true) + 14.0),
            num(MARGIN + 14.0)
        );
    }
    s.push_str("</g>\n");
}

/// Writes the submodel frames, outer ones first so that nested frames are drawn on top;
/// `p` shifts layout coordinates into the view box.
fn write_groups(s: &mut String, lay: &Layout, p: impl Fn((f64, f64)) -> (f64, f64)) {
    s.push_str("<g class=\"groups\">\n");
    let mut groups: Vec<(&String, &Rect)> =
        lay.groups.iter().filter(|(_, r)| !r.is_empty()).collect();
    groups.sort_by_key(|(g, _)| (g.matches('.').count(), g.as_str()));
    for (g, r) in groups {
        let (x0, y0) = p((r.x0, r.y0));
        let _ = writeln!(
            s,
            "<g class=\"group\"><title>{}</title><rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" rx=\"10\" ry=\"10\" fill=\"#f3f6f9\" fill-opacity=\"0.6\" stroke=\"#9aa5b1\" stroke-width=\"1\"/><text x=\"{}\" y=\"{}\" font-size=\"11\" font-style=\"italic\" fill=\"#52606d\">{}</text></g>",
            xml(g),
            num(x0),
            num(y0),
            num(r.x1 - r.x0),
            num(r.y1 - r.y0),
            num(x0 + 8.0),
            num(y0 + 14.0),
            xml(group_label(g))
        );
    }
    s.push_str("</g>\n");
}

/// Writes the power bonds: each a line with its half-arrow, its causal stroke and its
/// number; `p` shifts layout coordinates into the view box.
fn write_bonds(
    s: &mut String,
    model: &Model,
    c: &Causality,
    lay: &Layout,
    p: impl Fn((f64, f64)) -> (f64, f64),
) {
    let n = model.elements.len();
    s.push_str("<g class=\"bonds\" stroke-linecap=\"round\">\n");
    for (b, bond) in model.bonds.iter().enumerate() {
        if bond.from >= n || bond.to >= n {
            continue;
        }
        let (a, bb) = (p(lay.pos[bond.from]), p(lay.pos[bond.to]));
        let (start, end, d, shifted) = if bond.from == bond.to {
            // A bond from a node to itself: a short stub to its right.
            let st = (a.0 + lay.half[bond.from].0 + CLIP_PAD, a.1);
            (st, (st.0 + 24.0, st.1), (1.0, 0.0), 0.0)
        } else {
            let d = unit(bb.0 - a.0, bb.1 - a.1);
            let left = (d.1, -d.0);
            let o = lay.bond_offset[b];
            // Offsets are relative to the direction from the lower to the higher id.
            let o = if bond.from < bond.to { o } else { -o };
            let shift = |q: (f64, f64)| (q.0 + o * left.0, q.1 + o * left.1);
            let (st, en, d) = segment(shift(a), lay.half[bond.from], shift(bb), lay.half[bond.to]);
            (st, en, d, o)
        };
        let left = (d.1, -d.0);
        let perp = (-d.1, d.0);
        let _ = write!(
            s,
            "<g class=\"bond\" id=\"bond-{b}\"><line class=\"bondline\" x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{INK}\" stroke-width=\"1.4\"/>",
            num(start.0),
            num(start.1),
            num(end.0),
            num(end.1)
        );
        // Half-arrow: one barb on the left of the power direction.
        let barb = (
            end.0 - 10.0 * d.0 + 6.0 * left.0,
            end.1 - 10.0 * d.1 + 6.0 * left.1,
        );
        let _ = write!(
            s,
            "<path class=\"halfarrow\" d=\"M{} {} L{} {}\" stroke=\"{INK}\" stroke-width=\"1.4\" fill=\"none\"/>",
            num(end.0),
            num(end.1),
            num(barb.0),
            num(barb.1)
        );
        // Causal stroke across the end that receives effort.
        if let Some(&r) = c.effort_receiver.get(b) {
            let at = if r == bond.to {
                Some(end)
            } else if r == bond.from {
                Some(start)
            } else {
                None
            };
            if let Some(q) = at {
                let _ = write!(
                    s,
                    "<line class=\"stroke\" x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{INK}\" stroke-width=\"2.2\"/>",
                    num(q.0 - 7.0 * perp.0),
                    num(q.1 - 7.0 * perp.1),
                    num(q.0 + 7.0 * perp.0),
                    num(q.1 + 7.0 * perp.1)
                );
            }
        }
        // Bond number at the middle, on the right of the power direction (on the outer side
        // for parallel bonds).
        let side = if shifted > 0.0 { 8.0 } else { -8.0 };
        let m = (
            (start.0 + end.0) / 2.0 + side * left.0,
            (start.1 + end.1) / 2.0 + side * left.1 + 3.0,
        );
        let _ = writeln!(
            s,
            "<text class=\"bondnum\" x=\"{}\" y=\"{}\" font-size=\"8\" text-anchor=\"middle\" fill=\"{MUTED}\">{b}</text></g>",
            num(m.0),
            num(m.1)
        );
    }
    s.push_str("</g>\n");
}

/// Writes the signal bonds of the sensors: dashed lines with an arrowhead at the sensor,
/// or at the junction for sensors `inverted` into sources; `p` shifts layout coordinates
/// into the view box.
fn write_signals(
    s: &mut String,
    model: &Model,
    inverted: &BTreeSet<usize>,
    lay: &Layout,
    p: impl Fn((f64, f64)) -> (f64, f64),
) {
    let n = model.elements.len();
    s.push_str("<g class=\"signals\">\n");
    for (k, sen) in model.sensors.iter().enumerate() {
        let (Some(sp), true) = (lay.sensor_pos[k], sen.junction < n) else {
            continue;
        };
        let j = p(lay.pos[sen.junction]);
        let sp = p(sp);
        let inv = inverted.contains(&k);
        let (from, fh, to, th) = if inv {
            (sp, lay.sensor_half[k], j, lay.half[sen.junction])
        } else {
            (j, lay.half[sen.junction], sp, lay.sensor_half[k])
        };
        let (start, tip, d) = segment(from, fh, to, th);
        let perp = (-d.1, d.0);
        let color = if inv { INVERTED } else { SIGNAL };
        let _ = writeln!(
            s,
            "<g class=\"signal\"><line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{color}\" stroke-width=\"1.2\" stroke-dasharray=\"4 3\"/><path class=\"arrowhead\" d=\"M{} {} L{} {} L{} {} Z\" fill=\"{color}\"/></g>",
            num(start.0),
            num(start.1),
            num(tip.0 - 7.0 * d.0),
            num(tip.1 - 7.0 * d.1),
            num(tip.0),
            num(tip.1),
            num(tip.0 - 9.0 * d.0 + 4.0 * perp.0),
            num(tip.1 - 9.0 * d.1 + 4.0 * perp.1),
            num(tip.0 - 9.0 * d.0 - 4.0 * perp.0),
            num(tip.1 - 9.0 * d.1 - 4.0 * perp.1)
        );
    }
    s.push_str("</g>\n");
}

/// Writes the labels of the elements and the sensors (those `inverted` into sources in
/// their own colour); they come last so that they sit on top of the bonds; `p` shifts
/// layout coordinates into the view box.
fn write_labels(
    s: &mut String,
    model: &Model,
    inverted: &BTreeSet<usize>,
    lay: &Layout,
    p: impl Fn((f64, f64)) -> (f64, f64),
) {
    s.push_str("<g class=\"nodes\" text-anchor=\"middle\">\n");
    for (id, el) in model.elements.iter().enumerate() {
        let (x, y) = p(lay.pos[id]);
        let label = xml(&node_label(model, id));
        let junction = matches!(el.kind, Kind::Zero | Kind::One);
        let (size, weight) = if junction {
            (JUNCTION_FONT, " font-weight=\"bold\"")
        } else {
            (FONT, "")
        };
        let _ = writeln!(
            s,
            "<g class=\"node\"><title>{}</title><text x=\"{}\" y=\"{}\" font-size=\"{}\"{weight} fill=\"{INK}\">{label}</text></g>",
            xml(&el.name),
            num(x),
            num(y + 0.36 * size),
            num(size)
        );
    }
    for (k, sen) in model.sensors.iter().enumerate() {
        let Some(sp) = lay.sensor_pos[k] else {
            continue;
        };
        let (x, y) = p(sp);
        let inv = inverted.contains(&k);
        let tip = if inv {
            format!("{} (inverted into a source)", sen.name)
        } else {
            sen.name.clone()
        };
        let _ = writeln!(
            s,
            "<g class=\"sensor\"><title>{}</title><text x=\"{}\" y=\"{}\" fill=\"{}\">{}</text></g>",
            xml(&tip),
            num(x),
            num(y + 0.36 * FONT),
            if inv { INVERTED } else { SIGNAL },
            xml(&sensor_label(model, k, inv))
        );
    }
    s.push_str("</g>\n");
}
