//! The `indrive` command line: argument parsing, progress and output; glue only.

mod bench_cmd;
mod bench_preset;
mod cuda;
mod experiment_cmd;
mod experiment_estimate;
mod experiment_plan;
mod map_cmd;
#[cfg(target_os = "linux")]
mod memory;
mod progress;
mod report;
mod run_curves;
mod seeds_curves;
mod seeds_report;
mod settings_table;
mod sim_cmd;
mod success_curves;
mod train_cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "indrive",
    version,
    about = "Curiosity-driven driving: InDRiVE in Rust"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Maps: list the built-in towns, inspect, render, generate, read waypoints
    Map(map_cmd::MapArgs),
    /// The driving world: episodes with a driver, videos, speed
    Sim(sim_cmd::SimArgs),
    /// Trains DreamerV3 (or DreamerV2) on a task in a town
    Train(train_cmd::TrainArgs),
    /// Evaluates a trained agent: success and infraction rates, a video
    Eval(train_cmd::EvalArgs),
    /// InDRiVE phase 1: explores a town by curiosity alone (latent disagreement)
    Explore(train_cmd::ExploreArgs),
    /// InDRiVE phase 2: adapts an exploration run to a task, zero-shot in imagination on its
    /// logged rewards, then with a few task steps
    Finetune(train_cmd::FinetuneArgs),
    /// The paper's protocol end to end, with a report: exploration, zero-shot and few-shot
    /// adaptation, DreamerV3 / DreamerV2 from scratch, evaluation in a seen and an unseen town
    Experiment(experiment_cmd::ExperimentArgs),
    /// Merges experiments of one plan run with different seeds (`experiment --seed S`)
    /// into one report: each figure's mean over the seeds and its range
    Report(seeds_report::ReportArgs),
    /// Speed figures, beside the peer's where one is installed
    Bench(bench_cmd::BenchArgs),
    /// A training run's curves: its evaluations' success rate and metres per episode, its
    /// training return (PNG), and the evaluations as CSV, written into the run's folder
    Plot(run_curves::PlotArgs),
}

fn main() {
    // Output piped into `head` and closed early ends the program quietly, as other Unix
    // tools do, instead of panicking inside println!.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // A file grown past the file-size limit fails its write (an error that names the
    // file) instead of killing the process mid-write.
    #[cfg(unix)]
    // SAFETY: ignoring SIGXFSZ before any thread starts.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let cli = Cli::parse();
    #[cfg(target_os = "linux")]
    memory::watch();
    // The command runs on a thread of rayon's pool (with the main thread's 8 MiB of
    // stack), so that the worlds' parallel steps start on a busy worker, which keeps half
    // the work, rather than waking sleeping ones from outside the pool: 4 worlds on 2
    // threads stepped 1.80-2.03x as fast as one thread this way, 1.53-1.84x from outside.
    let _ = rayon::ThreadPoolBuilder::new()
        .stack_size(8 << 20)
        .build_global();
    let result = rayon::scope(|_| match cli.command {
        Command::Map(args) => map_cmd::run(args),
        Command::Sim(args) => sim_cmd::run(args),
        Command::Train(args) => train_cmd::run_train(args),
        Command::Eval(args) => train_cmd::run_eval(args),
        Command::Explore(args) => train_cmd::run_explore(args),
        Command::Finetune(args) => train_cmd::run_finetune(args),
        Command::Experiment(args) => experiment_cmd::run(args),
        Command::Report(args) => seeds_report::run(args),
        Command::Bench(args) => bench_cmd::run(args),
        Command::Plot(args) => run_curves::run(args),
    });
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// jemalloc is the allocator of the whole process, libtorch's tensors included (the
/// unprefixed build replaces malloc itself, which libtorch calls). glibc's malloc serves
/// large blocks (a batch's activations are tens of MB) with mmap and returns them on free,
/// so each update faulted in and zeroed the same pages again, about a tenth of a cpu-preset
/// update; glibc kept from that (no mmap, no trimming), jemalloc still took about 4% less
/// per update (2026-12-16, small size in bfloat16: 840 ms against 873, three calls each).
#[cfg(target_os = "linux")]
#[global_allocator]
static GLOBAL: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

/// jemalloc's options, read at its start. Freed pages are kept, never given back to the
/// system: with its default 10 s decay, an update touched about 500,000 fresh pages
/// (zeroed by the kernel on each fault) and took 1.6 times as long as with glibc; kept, an
/// update touches none. Kept pages are not always reused, so `memory::watch` hands them
/// back when they pile up.
#[cfg(target_os = "linux")]
#[allow(non_upper_case_globals)]
#[export_name = "malloc_conf"]
pub static malloc_conf: &[u8] = b"dirty_decay_ms:-1,muzzy_decay_ms:-1\0";
