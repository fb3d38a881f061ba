//! The extended residual set: more residuals than sensors, derived from the bond graph.
//!
//! The DBG gives one residual per sensor: the junction law each inverted sensor
//! over-determines. Two further kinds of relation come out of the same graph:
//!
//! * **Combined junctions.** Two residual sinks whose relations share a junction variable
//!   (the force of a compliance between two measured velocities, say) can be combined by
//!   eliminating it: with the variable `v` left symbolic (*cut*), the first relation is
//!   solved for `v` and the solution put into the second. What computed `v` — the
//!   compliance and its integrated state — drops out of the combined relation. Chains of
//!   such cuts combine three or more junctions. This is the bond-graph counterpart of the
//!   minimal structurally overdetermined sets of structural analysis.
//! * **Alternative sensor inversions.** A DBG with some sensors left out of the inversion
//!   ([`DiagnosticBondGraph::derive_without`]) computes their variables from the other
//!   sensors (through storage in integral causality), so its residuals do not read them.
//!
//! Every candidate's signature comes from reachability in the causal graph it was derived
//! on, with the cut variables blocked. [`DiagnosticBondGraph::extended`] then selects the
//! fewest candidates that isolate every component as well as all of them together do, and
//! builds one DBG holding them (imported relations bring their own integrated states).

use super::*;
use crate::fsm::cone;
use bgfdi_equations::var_name;
use bgfdi_expr::FastHashSet as HashSet;

/// At most this many residual sinks are combined into one relation.
const MAX_PARTS: usize = 4;
/// At most this many combined relations are tried per DBG (each costs an expansion).
const MAX_TRIES: usize = 400;
/// Alternative inversions leave out one sensor, or two when there are at most this many.
const PAIRS_UP_TO: usize = 6;
/// Alternative inversions are tried for models with at most this many sensors.
const MAX_SENSORS: usize = 24;
/// The exact search for the smallest selection visits at most this many subsets; beyond
/// it the selection is greedy (and says so).
const MAX_SUBSETS: usize = 2_000_000;

/// What the extension found, for the user: how many candidates, how the selection was made,
/// and what was skipped.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Extension {
    /// Candidate relations with distinct signatures (the DBG's own sinks included).
    pub candidates: usize,
    /// The selection is a smallest set that reaches the isolability of all candidates
    /// (exact search); false: a greedy one, not proven smallest.
    pub exact: bool,
    /// The number of distinct signatures (isolability classes, the undetectable class
    /// included) reached: the same with all candidates and with the selection.
    pub classes: usize,
    /// What was not tried, and why.
    pub notes: Vec<String>,
}

/// A candidate relation: its expression in its bank's pool, how it was derived, and what
/// it reads through the causal graph (for its signature).
#[derive(Clone, Debug)]
struct Candidate {
    bank: usize,
    expr: Id,
    origin: Origin,
    /// The residual of its bank whose sink it is evaluated at (the last part).
    at: usize,
    sources: Vec<Var>,
    /// It reads no integrated state: it sees a fault's effect as long as the fault lasts,
    /// and from the first sample of any record (no initial state to estimate).
    level: bool,
}

/// A DBG the candidates are derived on, with the pool their expressions live in.
struct Bank {
    dbg: DiagnosticBondGraph,
    pool: Pool,
    unused: Vec<SensorId>,
}

/// Whether `expr` divides by (or takes a negative power or the log of) something that
/// varies with the measurements or the states: a relation that an alternative inversion or
/// a cut made singular where that quantity vanishes (a crank's modulus `R sin θ` at
/// `θ = 0`). Such candidates are not offered; the DBG's own sinks are kept as they are.
fn singular_somewhere(pool: &Pool, expr: Id, n_syms: usize) -> bool {
    let varies = |id: Id| pool.vars(id).iter().any(|&v| v as usize >= n_syms);
    pool.reachable(&[expr])
        .into_iter()
        .any(|id| match pool.node(id) {
            bgfdi_expr::Node::Div(_, b) => varies(b),
            bgfdi_expr::Node::Call1(bgfdi_expr::Func::Log, a) => varies(a),
            bgfdi_expr::Node::Call2(bgfdi_expr::Func::Pow, a, b) => {
                varies(a) && pool.as_num(b).is_none_or(|e| e < 0.0)
            }
            _ => false,
        })
}

/// Whether `expr` (of a DBG's pool, rates put in) reads one of the DBG's integrated states.
fn reads_integrated_state(pool: &Pool, expr: Id, lay: Layout) -> bool {
    let states = lay.q(0)..lay.q(lay.n_integral);
    pool.vars(expr).iter().any(|v| states.contains(v))
}

/// The model symbols and measured values in a cone, sorted: what a signature reads.
fn sources_of(cone: &HashSet<Var>) -> Vec<Var> {
    let mut s: Vec<Var> = cone
        .iter()
        .copied()
        .filter(|v| matches!(v, Var::Sym(_) | Var::Measured(_)))
        .collect();
    s.sort();
    s
}

impl DiagnosticBondGraph {
    /// The extended DBG of `model`: the residual sinks of its DBG, relations that combine
    /// junctions, and residuals of alternative sensor inversions, reduced to the fewest
    /// that isolate every component as well as all candidates together (see the module
    /// documentation of `extended.rs` and docs/diagnosis.md, "Extended residuals").
    ///
    /// ```
    /// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
    /// let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    /// let (dbg, ext) = bgfdi_diagnosis::DiagnosticBondGraph::extended(&model).unwrap();
    /// assert!(dbg.residuals.len() > model.sensors.len());
    /// assert!(ext.classes > 7); // the DBG's four residuals give 7 classes of components
    /// ```
    pub fn extended(model: &Model) -> Result<(DiagnosticBondGraph, Extension), DbgError> {
        let base = DiagnosticBondGraph::derive(model)?;
        let mut ext = Extension::default();
        let mut banks = vec![Bank {
            pool: base.pool.clone(),
            dbg: base,
            unused: Vec::new(),
        }];
        let ns = model.sensors.len();
        if !banks[0].dbg.unknowns.is_empty() {
            ext.notes.push("alternative sensor inversions are not tried: the DBG solves numeric unknowns with every sample".into());
        } else if ns > MAX_SENSORS {
            ext.notes.push(format!(
                "alternative sensor inversions are not tried: more than {MAX_SENSORS} sensors"
            ));
        } else if ns >= 2 {
            let mut subsets: Vec<Vec<SensorId>> =
                model.sensor_ids().map(|(k, _)| vec![k]).collect();
            if (3..=PAIRS_UP_TO).contains(&ns) {
                for (a, _) in model.sensor_ids() {
                    for (b, _) in model.sensor_ids().filter(|(b, _)| *b > a) {
                        subsets.push(vec![a, b]);
                    }
                }
            }
            let (mut refused, mut numeric) = (0, 0);
            for unused in subsets {
                let set: BTreeSet<SensorId> = unused.iter().copied().collect();
                match DiagnosticBondGraph::derive_without(model, &set) {
                    Ok(d) if d.unknowns.is_empty() && !d.residuals.is_empty() => banks.push(Bank {
                        pool: d.pool.clone(),
                        dbg: d,
                        unused,
                    }),
                    Ok(d) if !d.unknowns.is_empty() => numeric += 1,
                    Ok(_) => {}
                    Err(_) => refused += 1,
                }
            }
            if refused > 0 {
                ext.notes.push(format!("{refused} alternative sensor inversions give no DBG (a causal conflict or a loop without the sensors left out) and are not used"));
            }
            if numeric > 0 {
                ext.notes.push(format!("{numeric} alternative sensor inversions solve numeric unknowns with every sample and are not used"));
            }
        }
        // Candidates, bank by bank; one per distinct signature.
        let components: Vec<Var> = crate::fsm::component_nodes(model, banks[0].dbg.graph())
            .into_iter()
            .map(|(v, _)| v)
            .collect();
        let mut candidates: Vec<Candidate> = Vec::new();
        // Each signature's candidate, by index: the first found, or the first that reads no
        // integrated state (it sees levels) where an earlier one with that signature does.
        let mut seen: BTreeMap<Vec<bool>, usize> = BTreeMap::new();
        let mut own_sigs: BTreeMap<Vec<bool>, bool> = BTreeMap::new();
        let mut singular = 0;
        for (b, bank) in banks.iter_mut().enumerate() {
            let found = candidates_of(model, bank, b, &mut ext.notes);
            for c in found {
                let own = b == 0 && c.origin.parts.len() == 1;
                let pool = &bank.pool;
                if !own && singular_somewhere(pool, c.expr, model.syms.len()) {
                    singular += 1;
                    continue;
                }
                let sig: Vec<bool> = components.iter().map(|v| c.sources.contains(v)).collect();
                // The DBG's own sinks are always kept as candidates (the first bank); another
                // relation with a sink's signature only where it sees levels and the sink
                // does not.
                if own {
                    own_sigs.insert(sig, c.level);
                    candidates.push(c);
                    continue;
                }
                if own_sigs.get(&sig).is_some_and(|&l| l || !c.level) {
                    continue;
                }
                match seen.get(&sig) {
                    None => {
                        seen.insert(sig, candidates.len());
                        candidates.push(c);
                    }
                    Some(&i) => {
                        if c.level && !candidates[i].level {
                            candidates[i] = c;
                        }
                    }
                }
            }
        }
        if singular > 0 {
            ext.notes.push(format!("{singular} candidate relations divide by a quantity that varies with the measurements or the states (singular where it vanishes) and are not offered"));
        }
        ext.candidates = candidates.len();
        let sigs: Vec<Vec<bool>> = candidates
            .iter()
            .map(|c| components.iter().map(|v| c.sources.contains(v)).collect())
            .collect();
        let kept = candidates
            .iter()
            .take_while(|c| c.bank == 0 && c.origin.parts.len() == 1)
            .count();
        let levels: Vec<bool> = candidates.iter().map(|c| c.level).collect();
        let (chosen, exact, classes) = select(&sigs, &levels, components.len(), kept);
        ext.exact = exact;
        ext.classes = classes;
        let picked: Vec<Candidate> = chosen.iter().map(|&i| candidates[i].clone()).collect();
        Ok((assemble(model, banks, &picked), ext))
    }
}

/// The candidates of one bank: its residual sinks, then the relations that combine two to
/// [`MAX_PARTS`] of them through cut junction variables.
fn candidates_of(
    model: &Model,
    bank: &mut Bank,
    b: usize,
    notes: &mut Vec<String>,
) -> Vec<Candidate> {
    let dbg = &bank.dbg;
    let graph = dbg.graph();
    let defs = graph.definitions();
    let roots: Vec<Var> = dbg
        .residuals
        .iter()
        .map(|r| Var::Residual(r.sensor))
        .collect();
    let cones: Vec<HashSet<Var>> = roots
        .iter()
        .map(|&r| cone(model, graph, &defs, r, &[]))
        .collect();
    let mut out: Vec<Candidate> = dbg
        .residuals
        .iter()
        .enumerate()
        .map(|(k, r)| Candidate {
            bank: b,
            expr: r.expr,
            origin: Origin {
                parts: r.origin.parts.clone(),
                cut: Vec::new(),
                unused: bank.unused.clone(),
            },
            at: k,
            sources: sources_of(&cones[k]),
            level: !r.uses_integral,
        })
        .collect();
    if dbg.residuals.len() < 2 {
        return out;
    }
    // Variables a cut may not take: what the integrated states' rates read and what a
    // derivative law differentiates (a symbolic placeholder has no derivative).
    let mut fixed: HashSet<Var> = HashSet::default();
    for q in &dbg.integral {
        fixed.extend(cone(model, graph, &defs, Var::Rate(q.element), &[]));
    }
    for rel in &graph.relations {
        if matches!(rel.rule, Rule::DerivativeLaw | Rule::StateOfLaw) {
            for &i in &rel.inputs {
                fixed.extend(cone(model, graph, &defs, i, &[]));
            }
        }
    }
    let cuttable = |v: &Var| matches!(v, Var::Effort(_) | Var::Flow(_)) && !fixed.contains(v);
    // A work list of (parts, cut), grown one part and one cut at a time.
    let mut tries = 0;
    let mut frontier: Vec<(Vec<usize>, Vec<Var>)> =
        (0..roots.len()).map(|k| (vec![k], Vec::new())).collect();
    let mut done: BTreeSet<(Vec<usize>, Vec<Var>)> = BTreeSet::new();
    'grow: while !frontier.is_empty() {
        let mut next = Vec::new();
        for (parts, cut) in frontier {
            if parts.len() >= MAX_PARTS {
                continue;
            }
            let mut inside: HashSet<Var> = HashSet::default();
            for &p in &parts {
                inside.extend(cone(model, graph, &defs, roots[p], &cut));
            }
            for (c, cone_c) in cones.iter().enumerate() {
                if parts.contains(&c) {
                    continue;
                }
                let mut shared: Vec<Var> = cone_c
                    .iter()
                    .copied()
                    .filter(|v| inside.contains(v) && cuttable(v) && !cut.contains(v))
                    .collect();
                shared.sort();
                for v in shared {
                    let mut p2 = parts.clone();
                    p2.push(c);
                    p2.sort();
                    let mut c2 = cut.clone();
                    c2.push(v);
                    c2.sort();
                    if !done.insert((p2.clone(), c2.clone())) {
                        continue;
                    }
                    // The cut must separate the parts: past it they may share only what
                    // the measured signals fix (and symbols), else what computed the
                    // shared rest would enter twice and cancel (no minimal relation).
                    let part_cones: Vec<HashSet<Var>> = p2
                        .iter()
                        .map(|&p| cone(model, graph, &defs, roots[p], &c2))
                        .collect();
                    let separated = part_cones.iter().enumerate().all(|(i, a)| {
                        part_cones[i + 1..].iter().all(|b| {
                            a.iter().all(|v| {
                                !b.contains(v)
                                    || fixed.contains(v)
                                    || c2.contains(v)
                                    || matches!(v, Var::Sym(_) | Var::Measured(_))
                            })
                        })
                    });
                    if !separated {
                        continue;
                    }
                    tries += 1;
                    if tries > MAX_TRIES {
                        notes.push(format!(
                            "combined relations: stopped after {MAX_TRIES} tries"
                        ));
                        break 'grow;
                    }
                    let Some((expr, at)) = combine(model, dbg, &mut bank.pool, &p2, &c2) else {
                        continue;
                    };
                    let level = !reads_integrated_state(&bank.pool, expr, dbg.layout());
                    let mut src: HashSet<Var> = HashSet::default();
                    for c in part_cones {
                        src.extend(c);
                    }
                    out.push(Candidate {
                        bank: b,
                        expr,
                        origin: Origin {
                            parts: p2.iter().map(|&p| dbg.residuals[p].sensor).collect(),
                            cut: c2.iter().map(|&v| var_name(model, v)).collect(),
                            unused: bank.unused.clone(),
                        },
                        at,
                        sources: sources_of(&src),
                        level,
                    });
                    next.push((p2, c2));
                }
            }
        }
        frontier = next;
    }
    out
}

/// The relation combining residuals `parts` of `dbg` with the junction variables `cut`
/// eliminated, built in `pool` (a pool holding `dbg`'s expressions): the residuals are
/// expanded with the cut variables left symbolic, all but one are solved for them (they
/// must enter affinely) and the solution is put into the remaining one. Also gives the
/// index of that one. `None` when it cannot be formed.
fn combine(
    model: &Model,
    dbg: &DiagnosticBondGraph,
    pool: &mut Pool,
    parts: &[usize],
    cut: &[Var],
) -> Option<(Id, usize)> {
    let graph = dbg.graph();
    let slots = Slots::new(model, &dbg.causality);
    let ob = slots.tear_base + 4 * graph.relations.len() as u32 + 64;
    let mut ex = Expander::new(model, graph, std::mem::take(pool)).tearing(slots.tear_base);
    let mut rules = Rules {
        model,
        slots: &slots,
        already: dbg.kept_integral.keys().copied().collect(),
        implicit: ImplicitLaws {
            next: slots.tear_base + 2 * graph.relations.len() as u32 + 1,
            laws: Vec::new(),
            unknown_min: slots.tear_base,
        },
        no_law: Vec::new(),
        kept_coupled: false,
    };
    let leaf = |v: Var, pool: &mut Pool| match cut.iter().position(|c| *c == v) {
        Some(i) => Some(pool.var(ob + i as u32)),
        None => slots.leaf(v, pool),
    };
    let mut rule = |pool: &mut Pool,
                    rel: &Relation,
                    memo: &HashMap<Var, Id>|
     -> Result<Id, Box<Problem>> { rules.relation(pool, rel, memo) };
    let exprs: Vec<Id> = parts
        .iter()
        .map(|&p| ex.expand(Var::Residual(dbg.residuals[p].sensor), &leaf, &mut rule))
        .collect();
    let clean = ex.errors().is_empty() && ex.undefined().is_empty() && ex.take_tears().is_empty();
    *pool = ex.finish().pool;
    if !clean || !rules.implicit.laws.is_empty() || !rules.no_law.is_empty() {
        return None;
    }
    let rates: Vec<Id> = dbg.integral.iter().map(|q| q.rate).collect();
    let exprs = slots.put_rates(pool, &exprs, &rates);
    let ph: Vec<u32> = (0..cut.len() as u32).map(|i| ob + i).collect();
    // Every cut variable must be read by two of the relations (else nothing is eliminated).
    let reads: Vec<Vec<u32>> = exprs.iter().map(|&e| pool.vars(e)).collect();
    if ph
        .iter()
        .any(|w| reads.iter().filter(|r| r.contains(w)).count() < 2)
    {
        return None;
    }
    for (r, &e) in exprs.iter().enumerate() {
        for &w in &ph {
            if reads[r].contains(&w) && !pool.is_affine_in(e, w) {
                return None;
            }
        }
    }
    // Evaluate at the last part that lets the others be solved for the cut variables.
    for at in (0..parts.len()).rev() {
        let rows: Vec<usize> = (0..parts.len()).filter(|&r| r != at).collect();
        let a: Vec<Vec<Id>> = rows
            .iter()
            .map(|&r| ph.iter().map(|&w| pool.diff(exprs[r], w)).collect())
            .collect();
        let zero = pool.num(0.0);
        let rest = pool.substitute(&rows.iter().map(|&r| exprs[r]).collect::<Vec<_>>(), |v| {
            ph.contains(&v).then_some(zero)
        });
        let b: Vec<Id> = rest.iter().map(|&e| pool.neg(e)).collect();
        let Some(sol) = pool.solve_linear(&a, &b) else {
            continue;
        };
        let last = pool.substitute(&[exprs[at]], |v| {
            ph.iter().position(|&w| w == v).map(|i| sol[i])
        })[0];
        if pool.vars(last).iter().any(|v| ph.contains(v)) {
            continue;
        }
        return Some((last, parts[at]));
    }
    None
}

/// The DBG's own sinks (the first `kept` candidates) and the fewest other candidates whose
/// signatures, with theirs, separate the components as all candidates together do (and
/// detect the same ones): an exact search by increasing size while the number of subsets
/// stays within [`MAX_SUBSETS`], else greedy. Earlier candidates are preferred. Gives the
/// chosen indices, whether the search was exact, and the number of classes reached.
///
/// The sinks are always kept: each is its junction's own law, the most direct relation
/// (fewest derivatives and integrated states), and the extended matrix then starts with
/// the DBG's columns. A set that drops some sinks can be smaller (on the closed-loop EMA, 6
/// residuals instead of 7 + 1), but its substitutes are numerically weaker.
fn select(
    sigs: &[Vec<bool>],
    levels: &[bool],
    n_comp: usize,
    kept: usize,
) -> (Vec<usize>, bool, usize) {
    let n = sigs.len();
    let extra = n - kept;
    let with_kept =
        |idx: &[usize]| -> Vec<usize> { (0..kept).chain(idx.iter().map(|&i| kept + i)).collect() };
    let key = |set: &[usize], j: usize| -> Vec<bool> { set.iter().map(|&c| sigs[c][j]).collect() };
    // Distinct signatures and the components detected, over all residuals of the set and
    // over its level-seeing ones alone: all four must be those of all candidates.
    let split = |set: &[usize]| -> (usize, usize) {
        let keys: BTreeSet<Vec<bool>> = (0..n_comp).map(|j| key(set, j)).collect();
        let detected = (0..n_comp)
            .filter(|&j| set.iter().any(|&c| sigs[c][j]))
            .count();
        (keys.len(), detected)
    };
    let classes = |set: &[usize]| -> (usize, usize, usize, usize) {
        let level: Vec<usize> = set.iter().copied().filter(|&c| levels[c]).collect();
        let (a, b) = split(set);
        let (c, d) = split(&level);
        (a, b, c, d)
    };
    let all: Vec<usize> = (0..n).collect();
    let target = classes(&all);
    // Exact: the kept sinks plus subsets of m extra candidates in lexicographic order,
    // while affordable.
    let mut visited = 0usize;
    for m in 0..=extra {
        let count = crate::placement::binomial(extra, m);
        if visited.saturating_add(count) > MAX_SUBSETS {
            break;
        }
        visited += count;
        let mut idx: Vec<usize> = (0..m).collect();
        loop {
            let set = with_kept(&idx);
            if classes(&set) == target {
                return (set, true, target.0);
            }
            if !crate::placement::next_combination(&mut idx, extra) {
                break;
            }
        }
    }
    // Greedy: add the candidate that separates most, then drop what is not needed.
    let mut set: Vec<usize> = (0..kept).collect();
    while classes(&set) != target {
        let best = (0..n)
            .filter(|c| !set.contains(c))
            .max_by_key(|&c| {
                let mut s = set.clone();
                s.push(c);
                (classes(&s), std::cmp::Reverse(c))
            })
            .expect("the full set reaches the target");
        set.push(best);
    }
    let mut i = set.len();
    while i > kept {
        i -= 1;
        let mut s = set.clone();
        s.remove(i);
        if classes(&s) == target {
            set = s;
        }
    }
    set.sort();
    (set, false, target.0)
}

/// One DBG holding the chosen candidates: the first bank's DBG with its residuals replaced,
/// and the relations of other banks imported with their integrated states (appended, named
/// `<state>~<unused sensors>`).
fn assemble(model: &Model, mut banks: Vec<Bank>, picked: &[Candidate]) -> DiagnosticBondGraph {
    let used_banks: BTreeSet<usize> = picked.iter().map(|c| c.bank).filter(|&b| b > 0).collect();
    let first = banks.remove(0);
    let mut dbg = first.dbg;
    let mut pool = first.pool;
    let lay0 = dbg.layout();
    let mut integral = dbg.integral.clone();
    // The states each imported bank's relations read (through the rates too), and where
    // each lands in the final layout.
    let mut placed: BTreeMap<usize, HashMap<usize, usize>> = BTreeMap::new();
    for &b in &used_banks {
        let bank = &banks[b - 1];
        let sl = bank.dbg.layout();
        let nqb = bank.dbg.integral.len();
        let reads = |id: Id| -> Vec<usize> {
            bank.pool
                .vars(id)
                .into_iter()
                .filter(|&v| v >= sl.q(0) && v < sl.du(0))
                .map(|v| (v - sl.q(0)) as usize)
                .collect()
        };
        let mut need: BTreeSet<usize> = BTreeSet::new();
        let mut stack: Vec<usize> = picked
            .iter()
            .filter(|c| c.bank == b)
            .flat_map(|c| reads(c.expr))
            .collect();
        while let Some(i) = stack.pop() {
            if i < nqb && need.insert(i) {
                stack.extend(reads(bank.dbg.integral[i].rate));
            }
        }
        let tag: Vec<&str> = bank
            .unused
            .iter()
            .map(|&k| model.sensors[k].name.as_str())
            .collect();
        let mut at: HashMap<usize, usize> = HashMap::default();
        for &i in &need {
            let q = &bank.dbg.integral[i];
            at.insert(i, integral.len());
            integral.push(IntegralState {
                element: q.element,
                name: format!("{}~{}", q.name, tag.join("~")),
                rate: q.rate, // replaced below, once imported
            });
        }
        placed.insert(b, at);
    }
    let nq = integral.len();
    let lay = Layout {
        n_syms: lay0.n_syms,
        n_sensors: lay0.n_sensors,
        n_integral: nq,
    };
    // The first bank's signal derivatives move behind the added states.
    let shift = (nq - lay0.n_integral) as u32;
    let moved = |v: u32| (v >= lay0.du(0)).then_some(v + shift);
    let mut roots: Vec<Id> = integral[..lay0.n_integral].iter().map(|q| q.rate).collect();
    let first_exprs: Vec<usize> = (0..picked.len()).filter(|&i| picked[i].bank == 0).collect();
    roots.extend(first_exprs.iter().map(|&i| picked[i].expr));
    if shift > 0 {
        let sub: HashMap<u32, Id> = (lay0.du(0)..lay0.du(0) + model.signals.len() as u32)
            .map(|v| (v, pool.var(moved(v).unwrap())))
            .collect();
        roots = pool.substitute(&roots, |v| sub.get(&v).copied());
    }
    for (i, q) in integral[..lay0.n_integral].iter_mut().enumerate() {
        q.rate = roots[i];
    }
    let mut exprs: Vec<Id> = vec![0; picked.len()];
    for (n, &i) in first_exprs.iter().enumerate() {
        exprs[i] = roots[lay0.n_integral + n];
    }
    // Import the other banks: measured values and symbols keep their slots; states and
    // signal derivatives move to the final layout.
    for &b in &used_banks {
        let bank = &banks[b - 1];
        let sl = bank.dbg.layout();
        let at = &placed[&b];
        let map = |target: &mut Pool, v: u32| -> Id {
            let nv = if v < sl.q(0) {
                v
            } else if v < sl.du(0) {
                lay.q(at[&((v - sl.q(0)) as usize)])
            } else {
                debug_assert!(
                    ((v - sl.du(0)) as usize) < model.signals.len(),
                    "an imported relation reads a placeholder or unknown slot"
                );
                lay.du((v - sl.du(0)) as usize)
            };
            target.var(nv)
        };
        let order: Vec<usize> = at
            .keys()
            .copied()
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let mut src: Vec<Id> = order.iter().map(|&i| bank.dbg.integral[i].rate).collect();
        let mine: Vec<usize> = (0..picked.len()).filter(|&i| picked[i].bank == b).collect();
        src.extend(mine.iter().map(|&i| picked[i].expr));
        let got = bank.pool.export(&src, &mut pool, map);
        let nqb = order.len();
        for (n, &i) in order.iter().enumerate() {
            integral[at[&i]].rate = got[n];
        }
        for (n, &i) in mine.iter().enumerate() {
            exprs[i] = got[nqb + n];
        }
    }
    let q_vars: Vec<u32> = (0..nq).map(|i| lay.q(i)).collect();
    let mut taken: BTreeSet<String> = BTreeSet::new();
    let residuals: Vec<Residual> = picked
        .iter()
        .zip(&exprs)
        .map(|(c, &expr)| {
            let base = if c.bank == 0 {
                &dbg.residuals[c.at]
            } else {
                &banks[c.bank - 1].dbg.residuals[c.at]
            };
            let names: Vec<&str> = c
                .origin
                .parts
                .iter()
                .map(|&k| model.sensors[k].name.as_str())
                .collect();
            let mut name = format!("r_{}", names.join("+"));
            for &k in &c.origin.unused {
                name.push('~');
                name.push_str(&model.sensors[k].name);
            }
            // Two relations of the same parts through different cuts: numbered.
            if !taken.insert(name.clone()) {
                let mut n = 2;
                while !taken.insert(format!("{name}#{n}")) {
                    n += 1;
                }
                name = format!("{name}#{n}");
            }
            let own = c.bank == 0 && c.origin.parts.len() == 1;
            Residual {
                sensor: base.sensor,
                name,
                junction: base.junction,
                sink: base.sink,
                direct: base.direct && c.origin.parts.len() == 1,
                expr,
                uses_integral: pool.vars(expr).iter().any(|v| q_vars.contains(v)),
                origin: c.origin.clone(),
                sources: (!own).then(|| c.sources.clone()),
            }
        })
        .collect();
    dbg.names = pool_names(model, &integral, &dbg.unknowns);
    dbg.integral = integral;
    dbg.residuals = residuals;
    dbg.pool = pool;
    dbg
}
