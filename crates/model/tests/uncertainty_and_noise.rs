//! Declarations of issue 10: parameter uncertainty (`+- 15%`, `+- 0.2`, before or after
//! the unit) and sensor noise (`noise 0.04 [A]`). `+-` is one token: `1 +- 0.2` is the
//! value 1 with an uncertainty of 0.2, never `1 + (-0.2)`.

use bgfdi_model::{parse_model, Uncertainty};

fn model(param: &str, sensor: &str) -> Result<bgfdi_model::Model, String> {
    let src = format!(
        "param R = {param}\nsignal on = step(0)\nSe U = on\nR r = R\n1 j\nU -> j\nj -> r\nDf i on j{sensor}\n"
    );
    parse_model("m.bg", &src).map_err(|d| d.render_plain())
}

#[test]
fn uncertainty_is_declared_not_subtracted() {
    for (text, want, delta) in [
        ("1.5 [Ohm] +- 15%", Some(Uncertainty::Relative(0.15)), 0.225),
        ("1.5 +- 15% [Ohm]", Some(Uncertainty::Relative(0.15)), 0.225),
        ("1.5 +- 0.2", Some(Uncertainty::Absolute(0.2)), 0.2),
        ("1.5 [Ohm] \"described\"", None, 0.0),
    ] {
        let m = model(text, "").unwrap();
        let p = &m.params[0];
        assert_eq!(p.value, 1.5, "{text}");
        assert_eq!(p.uncertainty, want, "{text}");
        assert!((p.delta() - delta).abs() < 1e-15, "{text}");
    }
    // An ordinary sum keeps its meaning.
    assert_eq!(model("1.5 + -0.2", "").unwrap().params[0].value, 1.3);
}

#[test]
fn bad_declarations_are_located_errors() {
    for (param, sensor, needle) in [
        ("1 +- -5%", "", "uncertainty of parameter `R`"),
        ("1 +- 150%", "", "uncertainty of parameter `R`"),
        ("1 [Ohm] +- 5% +- 3", "", "expected end of line"),
        ("1", " noise -1", "the noise of sensor `i`"),
        ("1", " noise", "expected"),
    ] {
        let e = model(param, sensor).unwrap_err();
        assert!(e.contains(needle), "{param} / {sensor}: {e}");
    }
    let m = model("1", " noise 0.04 [A]").unwrap();
    assert_eq!(m.sensors[0].noise, Some(0.04));
}
