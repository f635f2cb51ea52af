//! Helpers shared by the robot model tests (`eel_robot.rs`, `eel_paper.rs`): compile a
//! model of `models/eel/` and read its reports and parameters.

use eel::runtime::Tensor;
use std::path::{Path, PathBuf};

/// The path of `name` inside `models/eel/`.
pub fn model_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/eel")
        .join(name)
}

/// Compiles `models/eel/{name}`, panicking with the diagnostics on failure.
pub fn compile(name: &str) -> eel::Model {
    let p = model_path(name);
    eel::compile_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The value of the report labelled `label` in an evaluation.
pub fn report(model: &eel::Model, out: &eel::lang::model::Evaluation, label: &str) -> Tensor {
    let i = model
        .reports
        .iter()
        .position(|r| r.label == label)
        .unwrap_or_else(|| panic!("no report `{label}`"));
    out.reports[i].clone()
}

/// The (first entry of the) value of parameter `name`.
#[allow(dead_code)] // used by eel_robot.rs only
pub fn param(model: &eel::Model, name: &str) -> f64 {
    model
        .params
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no parameter `{name}`"))
        .value
        .data()[0]
}
