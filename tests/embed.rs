//! The embedding example works and agrees with the closed form.

#[path = "../examples/embed.rs"]
mod embed;

#[test]
fn embedding_example_matches_the_closed_form() {
    let (mass, deflection, dmass_db, ddefl_dh) = embed::run(800.0).unwrap();
    let (f, l, e, rho, b, h) = (800.0, 1.2, 70e9, 2700.0, 0.03, 0.06);
    let i = b * h * h * h / 12.0;
    let d = f * l * l * l / (3.0 * e * i);
    assert!((mass - rho * b * h * l).abs() < 1e-12 * mass);
    assert!((deflection - d).abs() < 1e-12 * d);
    assert!((dmass_db - rho * h * l).abs() < 1e-12 * dmass_db);
    // δ ∝ h^-3, so dδ/dh = -3 δ / h.
    assert!((ddefl_dh + 3.0 * d / h).abs() < 1e-10 * d / h);
}
