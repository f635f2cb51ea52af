//! `eelc`, the eel command line. Today it lists the operator registry; the `.eel`
//! language commands (`check`, `run`, `grad`, `optimize`) arrive with the language.
//!
//! Exit codes: 0 success, 1 failed run, 2 bad input.

use clap::{Parser, Subcommand};
use eel::runtime::{Arity, Attr, OpInfo};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "eelc",
    version,
    about = "eel: declarative MDO models with exact total derivatives"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the registered operators, or describe one.
    Ops {
        /// An operator name; without it, all operators are listed.
        name: Option<String>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
}

fn attr_text(a: &Attr) -> String {
    match a {
        Attr::Int(i) => i.to_string(),
        Attr::Float(x) => format!("{x:?}"),
        Attr::Bool(b) => b.to_string(),
        Attr::Str(s) => format!("{s:?}"),
        Attr::Ints(v) => format!("{v:?}"),
        Attr::Floats(v) => format!("{v:?}"),
    }
}

fn inputs_text(a: &Arity) -> String {
    match a {
        Arity::Fixed(names) => names.join(", "),
        Arity::Variadic(min) => format!("x... (at least {min})"),
    }
}

fn to_json(op: &OpInfo) -> serde_json::Value {
    let inputs = match &op.inputs {
        Arity::Fixed(names) => serde_json::json!({ "names": names }),
        Arity::Variadic(min) => serde_json::json!({ "variadic": true, "min": min }),
    };
    let attrs: Vec<_> = op
        .attrs
        .iter()
        .map(|a| {
            serde_json::json!({
                "name": a.name,
                "kind": a.kind.to_string(),
                "default": a.default.as_ref().map(attr_text),
            })
        })
        .collect();
    serde_json::json!({ "name": op.name, "summary": op.summary, "inputs": inputs, "attributes": attrs })
}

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

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Ops { name, json } => {
            let registry = eel::stdlib::registry();
            let ops: Vec<&OpInfo> = match &name {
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
                let v: Vec<_> = ops.iter().map(|o| to_json(o)).collect();
                println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
            } else {
                for op in ops {
                    println!("{}", describe(op));
                }
            }
            ExitCode::SUCCESS
        }
    }
}
