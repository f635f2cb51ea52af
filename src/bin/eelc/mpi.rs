//! Distribution over MPI ranks (the `mpi` cargo feature, rsmpi over the system's MPI):
//! `mpirun -n R eelc sweep ...` farms the points, `mpirun -n R eelc optimize --starts N`
//! the starts, out to the ranks with dynamic load balancing. Rank 0 hands out task
//! numbers one at a time, receives every result and alone writes the database and the
//! output; it computes tasks too, on a thread of its own (the main thread alone talks
//! MPI: `Threading::Funneled`). Every task is deterministic, so the results, and the
//! database, are those of a single-process run for any R. A task that fails is a failed
//! result, never a stopped rank.
//!
//! Messages (bytes): a worker sends `READY` (empty) once, then `RESULT` (the task number,
//! 8 bytes LE, then the encoded result) after each task; rank 0 answers each with `TASK`
//! (8 bytes) or `STOP`.

use mpi::Threading;
use mpi::point_to_point::MatchedReceiveVec;
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use std::sync::mpsc;
use std::time::Duration;

const READY: i32 = 1;
const RESULT: i32 = 2;
const TASK: i32 = 3;
const STOP: i32 = 4;

/// An initialized MPI world of more than one rank. Dropped on rank 0 before any
/// [`farm`] (rank 0 stopped on bad input), it stops the workers first, so no rank is
/// left waiting.
pub struct World {
    _universe: mpi::environment::Universe,
    world: SimpleCommunicator,
    farmed: std::cell::Cell<bool>,
}

impl Drop for World {
    fn drop(&mut self) {
        if self.world.rank() == 0 && !self.farmed.get() {
            farm(self, &[], &|_| Vec::new(), &mut |_, _| {});
        }
    }
}

impl World {
    /// Initializes MPI when this process was started by an MPI launcher (`mpirun`,
    /// `srun`) with more than one rank; `None` otherwise (then eelc runs as without the
    /// feature).
    pub fn init() -> Option<World> {
        let launched = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK", "PMI_RANK"]
            .iter()
            .any(|v| std::env::var_os(v).is_some());
        if !launched {
            return None;
        }
        let (universe, _) = mpi::initialize_with_threading(Threading::Funneled)?;
        let world = universe.world();
        if world.size() < 2 {
            return None;
        }
        Some(World {
            _universe: universe,
            world,
            farmed: std::cell::Cell::new(false),
        })
    }

    /// This process's rank.
    pub fn rank(&self) -> i32 {
        self.world.rank()
    }
}

/// Rank 0: computes `tasks` over all ranks (itself on a second thread), calling
/// `on_result` on this thread with each task's bytes as they arrive; then every worker
/// is stopped. Only the first call farms (the workers have stopped after it).
pub fn farm(
    w: &World,
    tasks: &[usize],
    work: &(dyn Fn(usize) -> Vec<u8> + Sync),
    on_result: &mut dyn FnMut(usize, Vec<u8>),
) {
    if w.farmed.replace(true) {
        return;
    }
    let world = &w.world;
    let workers = (world.size() - 1) as usize;
    let mut next = 0;
    let mut received = 0;
    let mut stopped = 0;
    std::thread::scope(|scope| {
        let (task_tx, task_rx) = mpsc::channel::<usize>();
        let (res_tx, res_rx) = mpsc::channel::<(usize, Vec<u8>)>();
        scope.spawn(move || {
            while let Ok(k) = task_rx.recv() {
                if res_tx.send((k, work(k))).is_err() {
                    break;
                }
            }
        });
        let mut local = Some(task_tx);
        let give_local = |next: &mut usize, local: &mut Option<mpsc::Sender<usize>>| {
            if *next < tasks.len()
                && let Some(tx) = local.as_ref()
                && tx.send(tasks[*next]).is_ok()
            {
                *next += 1;
                return;
            }
            *local = None;
        };
        give_local(&mut next, &mut local);
        while received < tasks.len() || stopped < workers {
            let mut idle = true;
            if let Some(probed) = world.any_process().immediate_matched_probe() {
                idle = false;
                let (data, status) = probed.matched_receive_vec::<u8>();
                let src = world.process_at_rank(status.source_rank());
                if status.tag() == RESULT && data.len() >= 8 {
                    let k = u64::from_le_bytes(data[..8].try_into().unwrap_or([0; 8])) as usize;
                    on_result(k, data[8..].to_vec());
                    received += 1;
                }
                if next < tasks.len() {
                    src.send_with_tag(&(tasks[next] as u64).to_le_bytes()[..], TASK);
                    next += 1;
                } else {
                    src.send_with_tag(&[0u8][..], STOP);
                    stopped += 1;
                }
            }
            if let Ok((k, bytes)) = res_rx.try_recv() {
                idle = false;
                on_result(k, bytes);
                received += 1;
                give_local(&mut next, &mut local);
            }
            if idle {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        drop(local);
    });
}

/// A worker rank: asks rank 0 for tasks and sends back `work`'s bytes until told to stop.
pub fn serve(w: &World, work: &dyn Fn(usize) -> Vec<u8>) {
    let root = w.world.process_at_rank(0);
    root.send_with_tag(&[0u8][..], READY);
    loop {
        let (data, status) = root.receive_vec::<u8>();
        if status.tag() != TASK || data.len() < 8 {
            break;
        }
        let k = u64::from_le_bytes(data[..8].try_into().unwrap_or([0; 8]));
        let mut msg = k.to_le_bytes().to_vec();
        msg.extend(work(k as usize));
        root.send_with_tag(&msg[..], RESULT);
    }
}

/// `mpirun -n R eelc optimize FILE --starts N`: the starts farmed out over the ranks;
/// rank 0 prints what `eelc optimize --starts N` prints.
pub fn multistart(
    w: World,
    file: &std::path::Path,
    sets: &[String],
    opts: &eel::optimize::Options,
    json: bool,
    record: Option<&std::path::Path>,
) -> std::process::ExitCode {
    use std::process::ExitCode;
    let model = if w.rank() == 0 {
        crate::common::load(file, sets)
    } else {
        eel::compile_file(file).ok().and_then(|mut m| {
            sets.iter()
                .all(|s| eel::apply_set(&mut m, s).is_ok())
                .then_some(m)
        })
    };
    let points = model
        .as_ref()
        .and_then(|m| eel::optimize::start_points(m, opts).ok());
    let work = |k: usize| -> Vec<u8> {
        match (&model, &points) {
            (Some(m), Some(p)) if k < p.len() => {
                eel::optimize::encode_start(&eel::optimize::run_start(m, opts, k, &p[k]))
            }
            _ => Vec::new(),
        }
    };
    if w.rank() != 0 {
        serve(&w, &work);
        return ExitCode::SUCCESS;
    }
    let (Some(model), Some(points)) = (&model, &points) else {
        if let Some(m) = &model
            && let Err(e) = eel::optimize::start_points(m, opts)
        {
            eprintln!("error: {e}");
        }
        return ExitCode::from(2);
    };
    if record.is_some() {
        eprintln!("error: --record with --starts is not supported under MPI yet");
        return ExitCode::from(2);
    }
    let tasks: Vec<usize> = (0..points.len()).collect();
    let mut starts: Vec<Option<eel::optimize::StartOutcome>> =
        (0..points.len()).map(|_| None).collect();
    farm(&w, &tasks, &work, &mut |k, bytes| {
        if let (Some(slot), Some(s)) = (
            starts.get_mut(k),
            eel::optimize::decode_start(model, k, &bytes),
        ) {
            *slot = Some(s);
        }
    });
    let starts: Vec<eel::optimize::StartOutcome> = starts
        .into_iter()
        .enumerate()
        .map(|(k, s)| s.unwrap_or_else(|| eel::optimize::run_start(model, opts, k, &points[k])))
        .collect();
    let outcome = eel::optimize::outcome(model, opts, starts);
    crate::optimize::print_multistart(file, model, &outcome, json)
}
