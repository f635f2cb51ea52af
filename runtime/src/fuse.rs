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
//! A vector group whose values have fewer than `CompileOptions::fuse_vectors_from`
//! elements stays unfused unless its outputs are all full sums (a small kernel's per-call
//! bookkeeping costs more than it saves; a sums-only kernel computes its gradient in one
//! pass). A vector group reads a contiguous view of another value — a unit-step slice, an
//! `index` of a leading axis, a reshape ([`Operator::flat_view`](crate::Operator)) — in
//! place, at its offset; a view instruction that nothing else reads then disappears.
//! Instruction order stays topological; surviving values are renumbered in order.
//!
//! Before the walk, a product read by nothing but a sum with a one-element value or a
//! value of its shape, `matmul(A, x) + b`, becomes one `matmul_add` instruction (an
//! affine map; half the instructions of a chain of them, the same values and
//! derivatives).

use crate::ops::fused::{Fused, ScalarOp, Step};
use crate::ops::matmul::MatmulAdd;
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
    fold_affine(p);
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
    // The contiguous view each value is of another (a slice or reshape whose elements are
    // a range of its input's, followed through views of views): (root value, offset).
    let mut view: Vec<Option<(u32, usize)>> = vec![None; nv];
    for ins in &old {
        if let ([x], [y]) = (&ins.inputs[..], &ins.outputs[..])
            && let Some(off) = ins.op.flat_view(&p.values[*x as usize].shape)
        {
            let (root, base) = view[*x as usize].unwrap_or((*x, 0));
            view[*y as usize] = Some((root, base + off));
        }
    }
    let mut member_of = vec![u32::MAX; old.len()];
    let cx = Ctx {
        p,
        old: &old,
        consumers: &consumers,
        is_output: &is_output,
        view: &view,
        min_vector,
    };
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
                fused += close(&cx, &member_of, open.take(), &mut out);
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
            fused += close(&cx, &member_of, open.take(), &mut out);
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
    fused += close(&cx, &member_of, open.take(), &mut out);
    p.instrs = out;
    drop_unread(p);
    compact(p);
    fused
}

/// Rewrites `add(matmul(a, b), c)` — a product read by nothing but a sum with a
/// one-element value or a value of the product's shape — as one [`MatmulAdd`]
/// instruction (an affine map `A x + b`: one instruction where there were two, the same
/// values and derivatives); returns how many. The product's instruction goes, its value
/// with it.
fn fold_affine(p: &mut Program) -> usize {
    let nv = p.values.len();
    let mut readers = vec![0u32; nv];
    for &(_, v) in &p.outputs {
        readers[v as usize] += 1;
    }
    let mut def_of = vec![usize::MAX; nv];
    for (k, ins) in p.instrs.iter().enumerate() {
        for &v in &ins.inputs {
            readers[v as usize] += 1;
        }
        for &o in &ins.outputs {
            def_of[o as usize] = k;
        }
    }
    let mut gone = vec![false; p.instrs.len()];
    let mut folded = 0;
    for k in 0..p.instrs.len() {
        let ins = &p.instrs[k];
        if ins.op.fusable() != Some(ScalarOp::Add)
            || ins.inputs.len() != 2
            || ins.outputs.len() != 1
        {
            continue;
        }
        let so = &p.values[ins.outputs[0] as usize].shape;
        for j in 0..2 {
            let (t, c) = (ins.inputs[j], ins.inputs[1 - j]);
            let m = def_of[t as usize];
            if t == c || m == usize::MAX || gone[m] || readers[t as usize] != 1 {
                continue;
            }
            let mi = &p.instrs[m];
            let sc = &p.values[c as usize].shape;
            if mi.op.name() != "matmul"
                || mi.inputs.len() != 2
                || mi.outputs.len() != 1
                || &p.values[t as usize].shape != so
                || !(sc.numel() == 1 || sc == so)
            {
                continue;
            }
            let members = [
                (mi.op.name().to_string(), mi.location.clone()),
                (ins.op.name().to_string(), ins.location.clone()),
            ];
            let fused = Instr {
                op: Arc::new(MatmulAdd { members }),
                inputs: smallvec::smallvec![mi.inputs[0], mi.inputs[1], c],
                outputs: ins.outputs.clone(),
                location: ins.location.clone(),
                kernel: None,
            };
            p.instrs[k] = fused;
            gone[m] = true;
            folded += 1;
            break;
        }
    }
    if folded > 0 {
        let mut k = 0;
        p.instrs.retain(|_| {
            k += 1;
            !gone[k - 1]
        });
        compact(p);
    }
    folded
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

/// What `close` reads of the program being fused.
struct Ctx<'a> {
    p: &'a Program,
    /// The instructions before fusion.
    old: &'a [Instr],
    /// The instructions reading each value.
    consumers: &'a [SmallVec<[u32; 2]>],
    /// Whether each value is a program output.
    is_output: &'a [bool],
    /// The contiguous view each value is (root value, offset).
    view: &'a [Option<(u32, usize)>],
    /// The fewest elements of a vector kernel whose outputs are not all full sums.
    min_vector: usize,
}

/// Removes instructions whose results nothing reads any more (views that kernels now
/// read in place), last to first.
fn drop_unread(p: &mut Program) {
    let mut readers = vec![0usize; p.values.len()];
    for &(_, v) in &p.outputs {
        readers[v as usize] += 1;
    }
    for ins in &p.instrs {
        for &v in &ins.inputs {
            readers[v as usize] += 1;
        }
    }
    let mut keep = vec![true; p.instrs.len()];
    for (k, ins) in p.instrs.iter().enumerate().rev() {
        if ins.outputs.iter().all(|&v| readers[v as usize] == 0) {
            keep[k] = false;
            for &v in &ins.inputs {
                readers[v as usize] -= 1;
            }
        }
    }
    let mut k = 0;
    p.instrs.retain(|_| {
        k += 1;
        keep[k - 1]
    });
}

/// Emits a closed group: one fused instruction, or its lone member as it was.
fn close(cx: &Ctx<'_>, member_of: &[u32], g: Option<Group>, out: &mut Vec<Instr>) -> usize {
    let (p, old) = (cx.p, cx.old);
    let Some(g) = g else { return 0 };
    // Small vectors: a kernel's per-call bookkeeping costs more than the memory traffic
    // it saves, except when its outputs are all full sums (one pass computes values and
    // gradients, `Fused::forward_linearize`).
    // A member's value is a kernel output when something outside the group reads it.
    let read_outside = |y: u32| {
        cx.is_output[y as usize]
            || cx.consumers[y as usize]
                .iter()
                .any(|&c| member_of[c as usize] != g.serial)
    };
    let sums_only = || {
        g.members.iter().all(|&k| {
            !read_outside(old[k].outputs[0]) || old[k].op.fusable() == Some(ScalarOp::Sum)
        })
    };
    if g.members.len() < 2 || (g.numel > 1 && g.numel < cx.min_vector && !sums_only()) {
        out.extend(g.members.iter().map(|&k| old[k].clone()));
        return 0;
    }
    // Ids: the group's loads first (in order of first use), then one per member. A vector
    // group reads a contiguous view of a value in place: the load is (root, offset).
    let mut id_of: std::collections::HashMap<u32, u32> = std::collections::HashMap::new();
    let mut inputs: SmallVec<[u32; 4]> = SmallVec::new();
    let mut loads: Vec<(u32, usize)> = Vec::new();
    let mut scalar_in = Vec::new();
    for &k in &g.members {
        for &v in &old[k].inputs {
            let inside =
                matches!(p.values[v as usize].def, Def::Instr(d) if member_of[d] == g.serial);
            if inside || id_of.contains_key(&v) {
                continue;
            }
            let (root, off) = cx.view[v as usize]
                .filter(|_| g.numel > 1)
                .unwrap_or((v, 0));
            let arg = match inputs.iter().position(|&u| u == root) {
                Some(a) => a,
                None => {
                    inputs.push(root);
                    inputs.len() - 1
                }
            };
            id_of.insert(v, loads.len() as u32);
            loads.push((arg as u32, off));
            scalar_in.push(g.numel > 1 && p.values[v as usize].shape.numel() == 1);
        }
    }
    let n_in = loads.len() as u32;
    let mut steps: Vec<Step> = Vec::with_capacity(g.members.len());
    let mut members: Vec<Vec<(String, crate::Location)>> = Vec::with_capacity(g.members.len());
    let mut outputs: SmallVec<[u32; 2]> = SmallVec::new();
    let mut out_ids = Vec::new();
    let mut out_shapes = Vec::new();
    // In a scalar kernel a one-element constant operand of a product, sum or difference
    // goes into the step (`MulK`, `AddK`, `KSub`), and a product with a constant read
    // only by a sum with a constant becomes one `Affine` step: the same roundings in the
    // same order, one step less on the kernel's serial chain.
    let konst = |v: u32| match p.values[v as usize].def {
        Def::Const(c) if g.numel == 1 => p.consts[c].data().first().copied(),
        _ => None,
    };
    for &k in &g.members {
        let ins = &old[k];
        let op = ins.op.fusable().expect("members are fusable");
        let y = ins.outputs[0];
        let member = (ins.op.name().to_string(), ins.location.clone());
        let (op, x, z) = if op.is_binary() {
            let (x, z) = (ins.inputs[0], ins.inputs[1]);
            match (op, konst(x), konst(z)) {
                (ScalarOp::Mul, None, Some(c)) => (ScalarOp::MulK(c), x, x),
                (ScalarOp::Mul, Some(c), None) => (ScalarOp::MulK(c), z, z),
                (ScalarOp::Add, None, Some(c)) => (ScalarOp::AddK(c), x, x),
                (ScalarOp::Add, Some(c), None) => (ScalarOp::AddK(c), z, z),
                // a - c is a + (-c) in IEEE arithmetic.
                (ScalarOp::Sub, None, Some(c)) => (ScalarOp::AddK(-c), x, x),
                (ScalarOp::Sub, Some(c), None) => (ScalarOp::KSub(c), z, z),
                _ => (op, x, z),
            }
        } else {
            (op, ins.inputs[0], ins.inputs[0])
        };
        let (a, b) = (id_of[&x], id_of[&z]);
        let last = (n_in as usize + steps.len()).checked_sub(1);
        // In a vector kernel the square of a difference read by nothing else is one
        // `SqDiff` step: one pass over the chunk less, the same roundings.
        let squares_last_difference = || {
            op == ScalarOp::Square
                && g.numel > 1
                && last == Some(a as usize)
                && a >= n_in
                && steps.last().is_some_and(|p| p.op == ScalarOp::Sub)
                && !out_ids.contains(&a)
                && cx.consumers[x as usize].len() == 1
                && !cx.is_output[x as usize]
        };
        if squares_last_difference() {
            if let Some(prev) = steps.last_mut() {
                prev.op = ScalarOp::SqDiff;
            }
            if let Some(m) = members.last_mut() {
                m.push(member);
            }
            id_of.insert(y, a);
        } else if let (ScalarOp::AddK(c), Some(last)) = (op, last)
            && a as usize == last
            && a >= n_in
            && let Some(prev) = steps.last_mut()
            && let ScalarOp::MulK(m) = prev.op
            && !out_ids.contains(&a)
            && cx.consumers[x as usize].len() == 1
            && !cx.is_output[x as usize]
        {
            prev.op = ScalarOp::Affine(m, c);
            if let Some(m) = members.last_mut() {
                m.push(member);
            }
            id_of.insert(y, a);
        } else {
            let id = n_in + steps.len() as u32;
            id_of.insert(y, id);
            steps.push(Step { op, a, b });
            members.push(vec![member]);
        }
        if read_outside(y) {
            outputs.push(y);
            out_ids.push(id_of[&y]);
            out_shapes.push(p.values[y as usize].shape.clone());
        }
    }
    let arg_numel: Vec<usize> = inputs
        .iter()
        .map(|&v| p.values[v as usize].shape.numel())
        .collect();
    let kernel = Fused::new(
        loads, &arg_numel, steps, out_ids, out_shapes, g.numel, scalar_in, members,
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
