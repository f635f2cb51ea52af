//! The fusion pass: groups chains of elementwise instructions of a compiled [`Program`]
//! into [`Fused`] kernels (`crate::ops::fused`), so that a chain of scalar `let`s runs
//! as a register machine and a chain of vector operations reads memory once.
//!
//! One left-to-right walk over the instructions keeps one open group:
//! - an instruction whose operator declares a [`ScalarOp`] joins the group when its
//!   values fit it — in a *scalar* group every value has one element; in a *vector* group
//!   every value has the group's shape, except inputs from outside the group that have one
//!   element (broadcast), and a full `sum` of a group value ends a path (its result is read
//!   by no later member, since it is complete only after the last chunk);
//! - any other instruction that reads no value of the open group runs before the group
//!   (it is independent of it), so slices and products between the members do not split
//!   it; one that reads a group value closes the group first.
//!
//! A closed group of two or more members becomes one instruction whose outputs are the
//! member values read outside the group (by later instructions or as program outputs).
//! Instruction order stays topological; values keep their ids.

use crate::ops::fused::{Fused, ScalarOp, Step};
use crate::program::{Def, Instr, Program};
use smallvec::SmallVec;
use std::sync::Arc;

/// At most this many steps per kernel (a longer chain is split into several).
const MAX_STEPS: usize = 1 << 22;

/// A group being formed.
struct Group {
    /// Elements per value; 1 for a scalar group.
    numel: usize,
    /// The group's shape (vector groups).
    shape: crate::shape::Shape,
    /// Original instruction indices, in order.
    members: Vec<usize>,
    /// This group's serial number (values it defines are tagged with it).
    serial: u32,
}

/// Fuses `p`'s elementwise chains in place (see the module docs); returns how many
/// instructions went into kernels.
pub(crate) fn fuse(p: &mut Program, min_vector: usize) -> usize {
    let old = std::mem::take(&mut p.instrs);
    let nv = p.values.len();
    // Which group defines each value (u32::MAX: none).
    let mut group_of = vec![u32::MAX; nv];
    // Consumers of each value (instruction indices), for the group outputs.
    let mut consumers: Vec<SmallVec<[u32; 2]>> = vec![SmallVec::new(); nv];
    for (k, ins) in old.iter().enumerate() {
        for &v in &ins.inputs {
            if consumers[v as usize].last() != Some(&(k as u32)) {
                consumers[v as usize].push(k as u32);
            }
        }
    }
    let mut is_output = vec![false; nv];
    for &(_, v) in &p.outputs {
        is_output[v as usize] = true;
    }
    let mut member_of = vec![u32::MAX; old.len()];
    let mut out: Vec<Instr> = Vec::with_capacity(old.len());
    let mut open: Option<Group> = None;
    let mut serial = 0u32;
    let mut fused = 0usize;

    let numel = |p: &Program, v: u32| p.values[v as usize].shape.numel();

    for k in 0..old.len() {
        let ins = &old[k];
        let op = ins.op.fusable().filter(|_| ins.outputs.len() == 1);
        let Some(op) = op else {
            let reads_open = open
                .as_ref()
                .is_some_and(|g| ins.inputs.iter().any(|&v| group_of[v as usize] == g.serial));
            if reads_open {
                fused += close(
                    p,
                    &old,
                    open.take(),
                    &mut out,
                    &consumers,
                    &is_output,
                    &member_of,
                );
            }
            out.push(ins.clone());
            continue;
        };
        let y = ins.outputs[0];
        let arity_ok = if op.is_binary() {
            ins.inputs.len() == 2
        } else {
            ins.inputs.len() == 1
        };
        // The group this instruction would form or join: its element count and shape.
        let (n, shape) = if op == ScalarOp::Sum {
            if numel(p, y) != 1 {
                // A partial sum is not a kernel step.
                (0, None)
            } else {
                let x = ins.inputs[0];
                (numel(p, x), Some(p.values[x as usize].shape.clone()))
            }
        } else {
            (numel(p, y), Some(p.values[y as usize].shape.clone()))
        };
        let fits = |g: &Group| -> bool {
            if !arity_ok || n == 0 || g.members.len() >= MAX_STEPS {
                return false;
            }
            if g.numel > 1 && g.numel < min_vector {
                // Small vectors: a kernel's per-call bookkeeping costs more than the
                // memory traffic it saves.
                return false;
            }
            if g.numel == 1 {
                return n == 1 && ins.inputs.iter().all(|&v| numel(p, v) == 1);
            }
            if shape.as_ref() != Some(&g.shape) {
                return false;
            }
            ins.inputs.iter().all(|&v| {
                let own = group_of[v as usize] == g.serial;
                if p.values[v as usize].shape == g.shape {
                    // A value of the group's shape (a full sum's result never has it).
                    true
                } else {
                    numel(p, v) == 1 && !own
                }
            })
        };
        let joins = open.as_ref().is_some_and(fits);
        if !joins {
            fused += close(
                p,
                &old,
                open.take(),
                &mut out,
                &consumers,
                &is_output,
                &member_of,
            );
            let g = Group {
                numel: n,
                shape: shape.clone().unwrap_or_default(),
                members: Vec::new(),
                serial,
            };
            serial += 1;
            if fits(&g) {
                open = Some(g);
            } else {
                out.push(ins.clone());
                continue;
            }
        }
        let g = open.as_mut().expect("a group is open");
        g.members.push(k);
        member_of[k] = g.serial;
        group_of[y as usize] = g.serial;
    }
    fused += close(
        p,
        &old,
        open.take(),
        &mut out,
        &consumers,
        &is_output,
        &member_of,
    );
    p.instrs = out;
    compact(p);
    fused
}

/// Drops the values that fusion made internal to a kernel and renumbers the rest (in
/// their order), so that per-value tables of an evaluator stay the size of the program.
fn compact(p: &mut Program) {
    let nv = p.values.len();
    let mut used = vec![false; nv];
    for &(_, v) in p.inputs.iter().chain(&p.outputs) {
        used[v as usize] = true;
    }
    for ins in &p.instrs {
        for &v in ins.inputs.iter().chain(&ins.outputs) {
            used[v as usize] = true;
        }
    }
    let mut new_id = vec![u32::MAX; nv];
    let mut values = Vec::with_capacity(used.iter().filter(|&&u| u).count());
    for (v, value) in std::mem::take(&mut p.values).into_iter().enumerate() {
        if used[v] {
            new_id[v] = values.len() as u32;
            values.push(value);
        }
    }
    p.values = values;
    for (_, v) in p.inputs.iter_mut().chain(p.outputs.iter_mut()) {
        *v = new_id[*v as usize];
    }
    for (k, ins) in p.instrs.iter_mut().enumerate() {
        for v in ins.inputs.iter_mut() {
            *v = new_id[*v as usize];
        }
        for v in ins.outputs.iter_mut() {
            *v = new_id[*v as usize];
            p.values[*v as usize].def = Def::Instr(k);
        }
    }
}

/// Emits a closed group: one fused instruction, or its lone member as it was.
fn close(
    p: &Program,
    old: &[Instr],
    g: Option<Group>,
    out: &mut Vec<Instr>,
    consumers: &[SmallVec<[u32; 2]>],
    is_output: &[bool],
    member_of: &[u32],
) -> usize {
    let Some(g) = g else { return 0 };
    if g.members.len() < 2 {
        out.extend(g.members.iter().map(|&k| old[k].clone()));
        return 0;
    }
    // Ids: the group's inputs first (in order of first use), then one per member.
    let mut id_of: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    let mut inputs: SmallVec<[u32; 4]> = SmallVec::new();
    for &k in &g.members {
        for &v in &old[k].inputs {
            let inside =
                matches!(p.values[v as usize].def, Def::Instr(d) if member_of[d] == g.serial);
            if !inside && !id_of.contains_key(&v) {
                id_of.insert(v, inputs.len() as u32);
                inputs.push(v);
            }
        }
    }
    let n_in = inputs.len() as u32;
    let mut steps = Vec::with_capacity(g.members.len());
    let mut members = Vec::with_capacity(g.members.len());
    let mut outputs: SmallVec<[u32; 2]> = SmallVec::new();
    let mut out_ids = Vec::new();
    let mut out_shapes = Vec::new();
    for (s, &k) in g.members.iter().enumerate() {
        let ins = &old[k];
        let op = ins.op.fusable().expect("members are fusable");
        let y = ins.outputs[0];
        id_of.insert(y, n_in + s as u32);
        let a = id_of[&ins.inputs[0]];
        let b = if op.is_binary() {
            id_of[&ins.inputs[1]]
        } else {
            a
        };
        steps.push(Step { op, a, b });
        members.push((ins.op.name().to_string(), ins.location.clone()));
        let read_outside = is_output[y as usize]
            || consumers[y as usize]
                .iter()
                .any(|&c| member_of[c as usize] != g.serial);
        if read_outside {
            outputs.push(y);
            out_ids.push(n_in + s as u32);
            out_shapes.push(p.values[y as usize].shape.clone());
        }
    }
    let scalar_in = inputs
        .iter()
        .map(|&v| g.numel > 1 && p.values[v as usize].shape.numel() == 1)
        .collect();
    let kernel = Fused::new(
        n_in as usize,
        steps,
        out_ids,
        out_shapes,
        g.numel,
        scalar_in,
        members,
    );
    let location = old[g.members[0]].location.clone();
    let kernel = Arc::new(kernel);
    out.push(Instr {
        op: kernel.clone(),
        inputs,
        outputs,
        location,
        kernel: Some(kernel),
    });
    g.members.len()
}
