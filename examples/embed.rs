//! Embedding eel in a Rust program: compile a model from a string, override a parameter,
//! evaluate, and take exact derivatives — in a few lines.
//!
//! Run: `cargo run --release --example embed`

/// The model: a cantilevered rectangular beam of width b and height h under a tip load,
/// minimize its mass subject to a tip-deflection limit (Euler–Bernoulli: δ = F L³ / 3 E I).
pub const MODEL: &str = r#"
param F   = 500 [N]
param L   = 1.2 [m]
param E   = 70 [GPa]
param rho = 2700 [kg/m^3]
design b = 30 [mm] in [5, 100]
design h = 60 [mm] in [5, 200]
let I = b * h^3 / 12
let deflection = F * L^3 / (3 * E * I)
let mass = rho * b * h * L
minimize mass
subject to deflection <= 2 [mm]
report deflection
"#;

/// Compiles and evaluates the model; returns (mass, deflection, d mass/d b, d deflection/d h).
pub fn run(load_newtons: f64) -> Result<(f64, f64, f64, f64), Box<dyn std::error::Error>> {
    let mut model = eel::compile_str("beam.eel", MODEL)?;
    model.set_param("F", eel::Tensor::scalar(load_newtons))?;
    let mut ev = model.program.evaluator();
    let x = model.initial_design();
    let g = model.gradients(&mut ev, &x, eel::Mode::Auto)?;
    let mass = g.values.objective.unwrap_or(f64::NAN);
    let deflection = g.values.reports[0].data()[0];
    let dmass_db = g.objective.as_ref().map_or(f64::NAN, |o| o[0].data()[0]);
    let ddefl_dh = g.constraints[0][1].data()[0];
    Ok((mass, deflection, dmass_db, ddefl_dh))
}

#[allow(dead_code)]
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (mass, deflection, dmass_db, ddefl_dh) = run(500.0)?;
    println!(
        "mass = {mass:.4} kg, tip deflection = {:.4} mm",
        deflection * 1e3
    );
    println!("d mass / d b = {dmass_db:.4} kg/m, d deflection / d h = {ddefl_dh:.6} m/m");
    Ok(())
}
