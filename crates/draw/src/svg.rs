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
    let half: Vec<(f64, f64)> = (0..n).map(|e| node_half(model, e)).collect();

    // One-ports with a single bond to another node are attachments of that node, unless
    // that node is itself such a one-port (two one-ports bonded together).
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

    // ---- columns -------------------------------------------------------------------------
    let mut col = vec![0usize; n];
    let mut parent = vec![NONE; n];
    let mut order: Vec<usize> = Vec::new();
    let mut comps: Vec<(usize, usize)> = Vec::new(); // ranges of `order`
    let mut boundary: Vec<bool> = Vec::new(); // column starts a new part
    let mut comp_of = vec![NONE; n];
    let mut part_of = vec![NONE; n];
    let mut placed = vec![false; n];
    let mut depth = vec![0usize; n];

    for s in 0..n {
        if !backbone[s] || comp_of[s] != NONE {
            continue;
        }
        let ci = comps.len();
        // The component.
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

        // Start: the node carrying the first source (by element id), else the first node.
        let mut start = nodes[0];
        let mut best = usize::MAX;
        for &v in &nodes {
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

        // Parts: connected pieces within one subsystem.
        let mut parts: Vec<Vec<usize>> = Vec::new();
        for &v in &nodes {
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

        // Columns: breadth first within each part from its entries.
        let begin = order.len();
        let mut offset = 0usize;
        let mut prev_sub: Option<&str> = None;
        for &p in &sorted {
            let sub = model.elements[parts[p][0]].subsystem.as_str();
            let mut queue = VecDeque::new();
            for &v in &parts[p] {
                let mut best: Option<usize> = None;
                for &u in &badj[v] {
                    if placed[u] {
                        match best {
                            Some(b) if col[b] >= col[u] => {}
                            _ => best = Some(u),
                        }
                    }
                }
                if let Some(u) = best {
                    parent[v] = u;
                    depth[v] = 0;
                    queue.push_back(v);
                }
            }
            if queue.is_empty() {
                let root = if part_of[start] == p {
                    start
                } else {
                    parts[p][0]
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
                    if !placed[u] && part_of[u] == p && comp_of[u] == ci {
                        placed[u] = true;
                        parent[u] = v;
                        depth[u] = depth[v] + 1;
                        seen.push(u);
                        queue.push_back(u);
                    }
                }
            }
            for &v in &seen {
                col[v] = offset + depth[v];
            }
            order.extend_from_slice(&seen);
            if boundary.len() < offset + width {
                boundary.resize(offset + width, false);
            }
            if prev_sub.is_some_and(|ps| ps != sub) {
                boundary[offset] = true;
            }
            prev_sub = Some(sub);
            offset += width;
        }
        comps.push((begin, order.len()));
        // Part ids are per component: clear them for the next one.
        for &v in &nodes {
            part_of[v] = NONE;
        }
    }

    // ---- tracks --------------------------------------------------------------------------
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &v in &order {
        if parent[v] != NONE {
            children[parent[v]].push(v);
        }
    }
    let mut reach = col.clone();
    let mut heavy = vec![NONE; n];
    let mut heavy_end = col.clone();
    for &v in order.iter().rev() {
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
    let mut track = vec![NONE; n];
    let mut occupied: Vec<BTreeMap<usize, usize>> = Vec::new();
    let mut comp_first_track: BTreeSet<usize> = BTreeSet::new();
    let free = |occ: &BTreeMap<usize, usize>, lo: usize, hi: usize| -> bool {
        let lo = lo.saturating_sub(1);
        let hi = hi + 1;
        match occ.range(..=hi).next_back() {
            Some((_, &end)) => end < lo,
            None => true,
        }
    };
    let claim =
        |occupied: &mut Vec<BTreeMap<usize, usize>>, from: usize, lo: usize, hi: usize| -> usize {
            let mut t = from;
            while t < occupied.len() && t < from + TRACK_SEARCH {
                if free(&occupied[t], lo, hi) {
                    occupied[t].insert(lo, hi);
                    return t;
                }
                t += 1;
            }
            let t = occupied.len().max(from);
            occupied.resize(t + 1, BTreeMap::new());
            occupied[t].insert(lo, hi);
            t
        };
    for &(begin, end) in &comps {
        let base = occupied.len();
        comp_first_track.insert(base);
        for &v in &order[begin..end] {
            if track[v] == NONE {
                track[v] = claim(&mut occupied, base, col[v], heavy_end[v]);
            }
            for &u in &children[v] {
                if u == heavy[v] {
                    track[u] = track[v];
                } else {
                    track[u] = claim(&mut occupied, track[v] + 1, col[v] + 1, heavy_end[u]);
                }
            }
        }
    }

    // ---- attachments ---------------------------------------------------------------------
    let mut sensors_at: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut sensor_host = vec![NONE; model.sensors.len()];
    for (k, sen) in model.sensors.iter().enumerate() {
        let j = sen.junction;
        if j >= n {
            continue;
        }
        let h = host[j].unwrap_or(j);
        sensor_host[k] = h;
        sensors_at[h].push(k);
    }
    let sensor_half: Vec<(f64, f64)> = (0..model.sensors.len())
        .map(|k| {
            (
                text_width(&sensor_label(model, k, inverted.contains(&k)), FONT, false) / 2.0 + 3.0,
                LABEL_HH,
            )
        })
        .collect();
    let item_half = |it: Item| match it {
        Item::Element(e) => half[e],
        Item::Sensor(k) => sensor_half[k],
    };

    let mut elem_off = vec![(0.0f64, 0.0f64); n];
    let mut sensor_off = vec![(0.0f64, 0.0f64); model.sensors.len()];
    let mut cell = vec![Rect::EMPTY; n];
    for v in 0..n {
        if !backbone[v] {
            continue;
        }
        // Which sides the backbone bonds leave free.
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
        let mut ones: Vec<usize> = attach[v].clone();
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
        for &k in &sensors_at[v] {
            row(&mut top, &mut bottom, Item::Sensor(k), true);
        }

        let (hw, hh) = half[v];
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
        for (items, sign) in [(&top, -1.0), (&bottom, 1.0)] {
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
        if let Some(it) = west {
            let (iw, _) = item_half(it);
            let x = (-(hw + LEAD + iw)).min(rows_x0 - SIDE_GAP - iw);
            set(it, x, 0.0, &mut rect);
        }
        if let Some(it) = east {
            let (iw, _) = item_half(it);
            let x = (hw + LEAD + iw).max(rows_x1 + SIDE_GAP + iw);
            set(it, x, 0.0, &mut rect);
        }
        cell[v] = rect.pad(CELL_PAD);
    }

    // ---- coordinates ---------------------------------------------------------------------
    let ncols = order.iter().map(|&v| col[v] + 1).max().unwrap_or(0);
    boundary.resize(ncols, false);
    let mut left = vec![0.0f64; ncols];
    let mut right = vec![0.0f64; ncols];
    for &v in &order {
        left[col[v]] = left[col[v]].max(-cell[v].x0);
        right[col[v]] = right[col[v]].max(cell[v].x1);
    }
    let mut xs = vec![0.0f64; ncols];
    for c in 0..ncols {
        xs[c] = if c == 0 {
            left[0]
        } else {
            let gap = COL_GAP + if boundary[c] { PART_GAP } else { 0.0 };
            xs[c - 1] + (right[c - 1] + left[c] + gap).max(MIN_COL_STEP)
        };
    }

    let ntracks = occupied.len();
    let mut on_track: Vec<Vec<usize>> = vec![Vec::new(); ntracks];
    let mut spans: Vec<Vec<(usize, usize)>> = vec![Vec::new(); ntracks];
    for &v in &order {
        on_track[track[v]].push(v);
        let h = heavy[v];
        if h != NONE && col[h] > col[v] + 1 {
            spans[track[v]].push((col[v] + 1, col[h] - 1));
        }
    }
    let mut floor = vec![0.0f64; ncols];
    let mut global_max: f64 = 0.0;
    let mut base: f64 = 0.0;
    let mut ys = vec![0.0f64; ntracks];
    for t in 0..ntracks {
        if t > 0 && comp_first_track.contains(&t) {
            base = global_max;
        }
        let mut y = f64::NEG_INFINITY;
        for &v in &on_track[t] {
            y = y.max(floor[col[v]].max(base) - cell[v].y0);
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
            floor[col[v]] = floor[col[v]].max(f);
            global_max = global_max.max(f);
        }
        for &(a, b) in &spans[t] {
            for f in &mut floor[a..=b] {
                *f = f.max(y + 4.0 + TRACK_GAP);
            }
        }
    }

    let mut pos = vec![(0.0f64, 0.0f64); n];
    for &v in &order {
        pos[v] = (xs[col[v]], ys[track[v]]);
    }
    for e in 0..n {
        if let Some(h) = host[e] {
            pos[e] = (pos[h].0 + elem_off[e].0, pos[h].1 + elem_off[e].1);
        }
    }
    let sensor_pos: Vec<Option<(f64, f64)>> = (0..model.sensors.len())
        .map(|k| {
            let h = sensor_host[k];
            (h != NONE).then(|| (pos[h].0 + sensor_off[k].0, pos[h].1 + sensor_off[k].1))
        })
        .collect();

    // ---- parallel bonds ------------------------------------------------------------------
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

    // ---- groups and bounding box ---------------------------------------------------------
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
        bbox = bbox.union(*r);
    }
    if bbox.is_empty() {
        bbox = Rect::around(0.0, 0.0, 1.0, 1.0);
    }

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
    let inverted: BTreeSet<usize> = c.inverted.values().flatten().copied().collect();
    let lay = layout(model, &inverted);

    // Shift everything into a view box starting at the origin, below the title.
    let title = xml(&model.name);
    let desc = model.description.as_deref().map(xml);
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

    // Submodel frames, outer ones first.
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

    // Power bonds.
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

    // Signal bonds of the sensors.
    let inverted: BTreeSet<usize> = c.inverted.values().flatten().copied().collect();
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

    // Labels.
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
    s.push_str("</g>\n</svg>\n");
    s
}
