//! `eelc ops [NAME]`: list the registered operators, or describe one, as text or JSON
//! (`eel::json::OpJson`).

use crate::common::out;
use eel::json::attr_text;
use eel::runtime::{Arity, OpInfo};
use std::process::ExitCode;

fn inputs_text(a: &Arity) -> String {
    a.text()
}

/// `name(inputs) [attribute: kind = default, ...]` and the summary on the next line.
fn describe(op: &OpInfo) -> String {
    let attrs: Vec<String> = op
        .attrs
        .iter()
        .map(|a| match &a.default {
            Some(d) => format!("{}: {} = {}", a.name, a.kind, attr_text(d)),
            None => format!("{}: {} (required)", a.name, a.kind),
        })
        .collect();
    let mut s = format!("{}({})", op.name, inputs_text(&op.inputs));
    if !attrs.is_empty() {
        s.push_str(&format!(" [{}]", attrs.join(", ")));
    }
    format!("{s}\n    {}", op.summary)
}

/// Runs `eelc ops`.
pub fn ops(name: Option<&str>, json: bool) -> ExitCode {
    let registry = eel::stdlib::registry();
    let ops: Vec<&OpInfo> = match name {
        Some(n) => match registry.get(n) {
            Ok(op) => vec![op],
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(2);
            }
        },
        None => registry.iter().collect(),
    };
    if json {
        let doc: Vec<eel::json::OpJson> = ops.iter().map(|o| eel::json::OpJson::new(o)).collect();
        out!("{}", eel::json::to_string_pretty(&doc));
    } else {
        for op in ops {
            out!("{}", describe(op));
        }
    }
    ExitCode::SUCCESS
}
