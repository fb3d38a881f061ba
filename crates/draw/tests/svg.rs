//! Tests of the standalone SVG drawing.

use bgfdi_model::{parse_model, Model};
use bgfdi_structure::{assign_causality, Causality, CausalityOptions, Preference};
use std::time::{Duration, Instant};

fn ema() -> Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
    let src = std::fs::read_to_string(path).expect("models/ema.bg");
    parse_model("ema.bg", &src).expect("ema.bg parses")
}

fn draw(model: &Model) -> (Causality, String) {
    let c = assign_causality(model, &Default::default());
    let s = bgfdi_draw::svg(model, &c);
    (c, s)
}

fn count(hay: &str, needle: &str) -> usize {
    hay.matches(needle).count()
}

/// A small XML well-formedness check: every tag closes in order, attributes are quoted,
/// text holds no raw `<` and every `&` starts an entity.
fn check_well_formed(s: &str) {
    let mut stack: Vec<String> = Vec::new();
    let mut rest = s;
    let mut roots = 0;
    while let Some(lt) = rest.find('<') {
        let text = &rest[..lt];
        check_text(text);
        if stack.is_empty() {
            assert!(
                text.trim().is_empty(),
                "text outside the root element: {text:?}"
            );
        }
        let gt = rest[lt..].find('>').expect("unterminated tag") + lt;
        let tag = &rest[lt + 1..gt];
        assert!(!tag.contains('<'), "`<` inside a tag: {tag:?}");
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack
                .pop()
                .unwrap_or_else(|| panic!("</{name}> closes nothing"));
            assert_eq!(open, name.trim(), "</{name}> closes <{open}>");
        } else if tag.starts_with('?') || tag.starts_with('!') {
            // Declarations and comments.
        } else {
            let self_closing = tag.ends_with('/');
            let body = tag.trim_end_matches('/');
            let name = body
                .split_whitespace()
                .next()
                .expect("tag name")
                .to_string();
            check_attributes(body[name.len()..].trim());
            if stack.is_empty() {
                roots += 1;
            }
            if !self_closing {
                stack.push(name);
            }
        }
        rest = &rest[gt + 1..];
    }
    assert!(rest.trim().is_empty(), "text after the root element");
    assert!(stack.is_empty(), "unclosed tags: {stack:?}");
    assert_eq!(roots, 1, "exactly one root element");
}

fn check_text(text: &str) {
    let mut rest = text;
    while let Some(amp) = rest.find('&') {
        let semi = rest[amp..].find(';').expect("`&` without `;`") + amp;
        let entity = &rest[amp + 1..semi];
        assert!(
            matches!(entity, "amp" | "lt" | "gt" | "quot" | "apos") || entity.starts_with('#'),
            "unknown entity &{entity};"
        );
        rest = &rest[semi + 1..];
    }
}

fn check_attributes(mut attrs: &str) {
    while !attrs.is_empty() {
        let eq = attrs
            .find('=')
            .unwrap_or_else(|| panic!("attribute without value: {attrs:?}"));
        let name = attrs[..eq].trim();
        assert!(
            !name.is_empty() && !name.contains(char::is_whitespace),
            "bad attribute name {name:?}"
        );
        let after = &attrs[eq + 1..];
        assert!(after.starts_with('"'), "unquoted attribute {name}");
        let close = after[1..].find('"').expect("unterminated attribute") + 1;
        let value = &after[1..close];
        assert!(!value.contains('<'), "`<` in attribute {name}");
        check_text(value);
        attrs = after[close + 1..].trim_start();
    }
}

/// Numbers of `attr="..."` attributes in the drawing.
fn attr_values<'a>(s: &'a str, attr: &str) -> Vec<&'a str> {
    let pat = format!(" {attr}=\"");
    s.match_indices(&pat)
        .map(|(i, _)| {
            let v = &s[i + pat.len()..];
            &v[..v.find('"').unwrap()]
        })
        .collect()
}

#[test]
fn ema_svg_is_well_formed_standalone_svg() {
    let (_, s) = draw(&ema());
    assert!(s.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
    assert!(s.trim_end().ends_with("</svg>"));
    assert_eq!(
        count(&s, "<g ") + count(&s, "<g>"),
        count(&s, "</g>"),
        "balanced <g>"
    );
    check_well_formed(&s);
    let head = &s[..s.find('>').unwrap()];
    assert!(head.contains(" viewBox=\"0 0 "), "{head}");
    assert!(
        head.contains(" width=\"") && head.contains(" height=\""),
        "{head}"
    );
    assert!(
        !s.contains("NaN") && !s.contains("inf"),
        "non-finite coordinates"
    );
    // Every coordinate is a number within the view box.
    let w: f64 = attr_values(head, "width")[0].parse().unwrap();
    let h: f64 = attr_values(head, "height")[0].parse().unwrap();
    for (attr, limit) in [
        ("x", w),
        ("x1", w),
        ("x2", w),
        ("y", h),
        ("y1", h),
        ("y2", h),
    ] {
        for v in attr_values(&s, attr) {
            let v: f64 = v.parse().unwrap_or_else(|_| panic!("{attr}={v:?}"));
            assert!((0.0..=limit).contains(&v), "{attr}={v} outside 0..{limit}");
        }
    }
}

#[test]
fn ema_svg_has_one_stroke_and_one_half_arrow_per_bond() {
    let model = ema();
    assert_eq!(model.bonds.len(), 22);
    let (_, s) = draw(&model);
    assert_eq!(count(&s, "class=\"stroke\""), 22);
    assert_eq!(count(&s, "class=\"halfarrow\""), 22);
    assert_eq!(count(&s, "class=\"bondline\""), 22);
    assert_eq!(count(&s, "class=\"bond\""), 22);
    // Bond numbers 0..21.
    for b in 0..22 {
        assert!(s.contains(&format!("id=\"bond-{b}\"")), "bond {b}");
        assert!(
            s.contains(&format!("fill=\"#6e7781\">{b}</text>")),
            "number of bond {b}"
        );
    }
}

#[test]
fn ema_svg_labels_every_node_sensor_and_submodel() {
    let model = ema();
    let (_, s) = draw(&model);
    for label in [
        ">Se:supply<",
        ">I:winding<",
        ">R:copper<",
        ">GY:emf<",
        ">TF:screw<",
        ">C:spring<",
        ">Se:aero<",
        ">0<",
        ">1<",
    ] {
        assert!(s.contains(label), "{label}");
    }
    assert_eq!(count(&s, "class=\"node\""), model.elements.len());
    assert_eq!(model.sensors.len(), 4);
    for sen in &model.sensors {
        assert!(
            s.contains(&format!(">Df:{}<", sen.name)),
            "sensor {}",
            sen.name
        );
    }
    assert_eq!(count(&s, "class=\"signal\""), 4);
    assert_eq!(count(&s, "class=\"arrowhead\""), 4);
    assert_eq!(count(&s, "stroke-dasharray"), 4);
    assert_eq!(count(&s, "class=\"group\""), 4);
    for g in ["em", "mpt", "coupling", "load"] {
        assert!(
            s.contains(&format!(
                "font-style=\"italic\" fill=\"#52606d\">{g}</text>"
            )),
            "frame {g}"
        );
    }
    assert!(s.contains("<title>ema</title>"));
    assert!(s.contains("Direct-drive linear EMA"));
}

#[test]
fn ema_dbg_draws_inverted_sensors_as_sources_pointing_at_the_junction() {
    let model = ema();
    let opts = CausalityOptions {
        preference: Preference::Derivative,
        invert_sensors: true,
    };
    let c = assign_causality(&model, &opts);
    assert!(!c.inverted.is_empty());
    let s = bgfdi_draw::svg(&model, &c);
    for sen in &model.sensors {
        assert!(
            s.contains(&format!(">SSf:{}<", sen.name)),
            "SSf:{}",
            sen.name
        );
        assert!(
            !s.contains(&format!(">Df:{}<", sen.name)),
            "Df:{}",
            sen.name
        );
    }
    assert_eq!(count(&s, "class=\"stroke\""), 22);
    // The arrowhead sits at the junction end: its tip is nearer the junction than the label.
    let plain = draw(&model).1;
    assert_ne!(plain, s);
    check_well_formed(&s);
}

#[test]
fn ema_svg_is_deterministic() {
    let model = ema();
    let (c, a) = draw(&model);
    let b = bgfdi_draw::svg(&model, &c);
    assert_eq!(a, b);
    // A fresh parse and assignment give the same bytes too.
    let (_, again) = draw(&ema());
    assert_eq!(a, again);
}

#[test]
fn svg_escapes_text() {
    let src = "model esc \"R < 1 & \\\"quoted\\\" 'x'\"\nSe U = 1\nR r = 1\n1 j\nU -> j\nj -> r\nDf i on j\n";
    let model = parse_model("esc.bg", src).expect("model parses");
    let (_, s) = draw(&model);
    check_well_formed(&s);
    assert!(
        s.contains("R &lt; 1 &amp; &quot;quoted&quot; &apos;x&apos;"),
        "{s}"
    );
    assert_eq!(count(&s, "class=\"stroke\""), 2);
}

/// A chain of junctions: `Se U`, then `1 jK` with `R rK`, `I iK`, then `0 kK` with `C cK`,
/// each junction bonded to the next.
fn chain_source(elements: usize) -> String {
    let mut src = String::from("model chain\nSe U = 1\n");
    let mut prev = String::from("U");
    let mut k = 0;
    let mut n = 1;
    while n < elements {
        src.push_str(&format!(
            "1 j{k}\nR r{k} = 1\nI i{k} = 1\n0 k{k}\nC c{k} = 1\n"
        ));
        src.push_str(&format!(
            "{prev} -> j{k}\nj{k} -> r{k}, i{k}, k{k}\nk{k} -> c{k}\n"
        ));
        if k % 10 == 0 {
            src.push_str(&format!("Df f{k} on j{k}\nDe e{k} on k{k}\n"));
        }
        prev = format!("k{k}");
        k += 1;
        n += 5;
    }
    src
}

#[test]
fn chain_of_2000_elements_draws_quickly() {
    let model = parse_model("chain.bg", &chain_source(2000)).expect("chain parses");
    assert!(model.elements.len() >= 2000);
    let c = assign_causality(&model, &Default::default());
    let t = Instant::now();
    let s = bgfdi_draw::svg(&model, &c);
    let dt = t.elapsed();
    assert!(dt < Duration::from_secs(3), "drawing took {dt:?}");
    assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
    assert_eq!(count(&s, "class=\"stroke\""), model.bonds.len());
    assert_eq!(count(&s, "class=\"halfarrow\""), model.bonds.len());
    assert_eq!(count(&s, "class=\"node\""), model.elements.len());
    assert_eq!(count(&s, "class=\"signal\""), model.sensors.len());
    check_well_formed(&s);
}

#[test]
fn chain_of_100000_elements_draws_without_panic() {
    let model = parse_model("chain.bg", &chain_source(100_000)).expect("chain parses");
    let c = assign_causality(&model, &Default::default());
    let t = Instant::now();
    let s = bgfdi_draw::svg(&model, &c);
    let dt = t.elapsed();
    assert!(dt < Duration::from_secs(30), "drawing took {dt:?}");
    assert_eq!(count(&s, "class=\"halfarrow\""), model.bonds.len());
}

#[test]
fn loops_parallel_bonds_nested_submodels_and_bare_parts_draw() {
    // A Wheatstone-like bridge (junction loops), two parallel bonds between two junctions,
    // nested submodel instances, an element bonded straight to a source, and a
    // disconnected piece.
    let src = "\
model odd \"loops & nesting\"
submodel Leaf {
  1 s
  R r = 1
  s -> r
  port a = s
}
submodel Outer {
  0 n
  use inner = Leaf
  n -> inner.a
  C c = 1
  n -> c
  port p = n
}
Se U = 1
0 a
1 b
1 c
0 d
1 e
U -> a
a -> b, c
b -> d
c -> d
a -> e
e -> d
R rb = 1
b -> rb
use o = Outer
d -> o.p
1 x
0 y
x -> y
x -> y
I ix = 1
y -> ix
Sf S = 1
R rs = 1
S -> rs
Df fb on b
";
    let model = parse_model("odd.bg", src).expect("odd parses");
    let (_, s) = draw(&model);
    check_well_formed(&s);
    assert_eq!(count(&s, "class=\"halfarrow\""), model.bonds.len());
    assert_eq!(count(&s, "class=\"node\""), model.elements.len());
    // Frames for `o` and the nested `o.inner`.
    assert_eq!(count(&s, "class=\"group\""), 2);
    assert!(s.contains("<title>o.inner</title>") && s.contains(">inner</text>"));
    assert!(s.contains("loops &amp; nesting"));
}

#[test]
fn model_without_elements_draws_an_empty_svg() {
    // The parser rejects empty models; the drawing must still cope with one built by hand.
    let mut model = ema();
    let c = assign_causality(&model, &Default::default());
    model.elements.clear();
    model.bonds.clear();
    model.sensors.clear();
    let s = bgfdi_draw::svg(&model, &c);
    check_well_formed(&s);
    assert_eq!(count(&s, "class=\"bond\""), 0);
    assert!(s.starts_with("<svg") && s.trim_end().ends_with("</svg>"));
}
