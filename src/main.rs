//! The `biofilm` command line.

use biofilm::error::{Error, ErrorKind};
use biofilm::{app, log, petsc};
use clap::{Parser, Subcommand};
use mpi::traits::*;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "biofilm",
    about = "Biofilm growth in flow: monolithic FSI, substrate transport and growth on PETSc",
    disable_version_flag = true
)]
struct Cli {
    /// Print the versions of biofilm, PETSc and MPI.
    #[arg(short = 'V', long)]
    version: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run a case and write its results.
    Run {
        /// Case file (TOML).
        case: PathBuf,
        /// Output directory (default results/<case name>).
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Override a case value, e.g. --set mesh.refine=2 (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// No log lines.
        #[arg(short, long)]
        quiet: bool,
        /// Also log every Newton and Krylov solve.
        #[arg(short, long)]
        verbose: bool,
        /// Growth cases: continue from this checkpoint (checkpoint-gNNNN.h5).
        #[arg(long, value_name = "FILE")]
        restart: Option<PathBuf>,
        /// Transient FSI: start a new run from the state in another run's
        /// checkpoint (same mesh; Δt, solver and other settings may differ),
        /// at that checkpoint's time.
        #[arg(long, value_name = "FILE")]
        start_from: Option<PathBuf>,
        /// Replace the results of an earlier run in the output directory.
        #[arg(long)]
        overwrite: bool,
        /// PETSc options after `--`, e.g. -- -transport_ksp_monitor.
        #[arg(last = true)]
        petsc: Vec<String>,
    },
    /// A parameter study: one run per combination of the --vary values,
    /// collected into sweep.csv; started again, it resumes.
    Sweep {
        /// Case file (TOML).
        case: PathBuf,
        /// A case value and the values it takes, e.g. --vary
        /// growth.k3=1e-12,1e-11,1e-10 (repeatable: the cartesian product).
        #[arg(long = "vary", value_name = "KEY=V1,V2,...")]
        vary: Vec<String>,
        /// Override a case value in every run (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Sweep directory (default results/<case name>-sweep).
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Runs at a time.
        #[arg(short, long, default_value_t = 1)]
        jobs: usize,
        /// MPI ranks per run (more than 1: under mpirun, or $BIOFILM_MPIRUN,
        /// with $BIOFILM_MPIRUN_FLAGS).
        #[arg(long, default_value_t = 1)]
        ranks: usize,
        /// Replace an earlier sweep's results in the directory.
        #[arg(long)]
        overwrite: bool,
        /// No log lines.
        #[arg(short, long)]
        quiet: bool,
        /// PETSc options after `--`, passed to every run.
        #[arg(last = true)]
        petsc: Vec<String>,
    },
    /// Parse and validate a case, build and partition its mesh, print sizes.
    Check {
        case: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// PETSc options after `--`: their solver types are checked and
        /// options that no solver of the case reads are refused.
        #[arg(last = true)]
        petsc: Vec<String>,
    },
}

/// The x86 features the build was compiled with (`.cargo/config.toml`
/// builds for x86-64-v3) that `has` says the CPU lacks.
fn missing_cpu_features(has: impl Fn(&str) -> bool) -> Vec<&'static str> {
    let built_with = [
        ("avx2", cfg!(target_feature = "avx2")),
        ("fma", cfg!(target_feature = "fma")),
        ("bmi2", cfg!(target_feature = "bmi2")),
        ("avx512f", cfg!(target_feature = "avx512f")),
    ];
    built_with
        .iter()
        .filter(|(f, used)| *used && !has(f))
        .map(|(f, _)| *f)
        .collect()
}

#[cfg(target_arch = "x86_64")]
fn cpu_has(feature: &str) -> bool {
    match feature {
        "avx2" => std::arch::is_x86_feature_detected!("avx2"),
        "fma" => std::arch::is_x86_feature_detected!("fma"),
        "bmi2" => std::arch::is_x86_feature_detected!("bmi2"),
        "avx512f" => std::arch::is_x86_feature_detected!("avx512f"),
        _ => false,
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has(_feature: &str) -> bool {
    true
}

/// Exit 2 with a clear error on a CPU without the build's instructions.
fn exit_unless_the_cpu_runs_this_build() {
    let missing = missing_cpu_features(cpu_has);
    if !missing.is_empty() {
        eprintln!(
            "error: this build of biofilm uses {} instructions, which this CPU lacks (.cargo/config.toml builds for \
             x86-64-v3); rebuild for this CPU: RUSTFLAGS=\"-C target-cpu=native\" cargo build --release",
            missing.join(", ")
        );
        std::process::exit(2);
    }
}

fn main() {
    exit_unless_the_cpu_runs_this_build();
    let cli = Cli::parse();
    if cli.version {
        println!("biofilm {}", env!("CARGO_PKG_VERSION"));
        println!("PETSc   {}", petsc::version_string());
        println!(
            "MPI     {}",
            mpi::environment::library_version()
                .unwrap_or_else(|_| "unknown".into())
                .lines()
                .next()
                .unwrap_or("")
        );
        return;
    }
    let Some(command) = cli.command else {
        eprintln!("error: no command; try `biofilm run CASE.toml` or `biofilm --help`");
        std::process::exit(2);
    };
    // Before MPI and PETSc start (which takes a while): a stop request that
    // arrives during start-up is honoured at the end of the first step.
    biofilm::signals::install();
    let petsc_args = match &command {
        Command::Run { petsc, .. } => petsc.clone(),
        Command::Check { petsc, .. } => petsc.clone(),
        Command::Sweep { .. } => return run_sweep(&command),
    };
    let petsc = match petsc::Petsc::initialize("biofilm", &petsc_args) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(3);
        }
    };
    let world = petsc.world();
    let rank = world.rank();
    // Again: PETSc installs its own handlers for these signals.
    biofilm::signals::install();
    let quiet = matches!(command, Command::Run { quiet: true, .. });
    log::init(rank as usize, quiet);
    log::set_verbose(matches!(command, Command::Run { verbose: true, .. }));
    let result = match &command {
        Command::Run {
            case,
            output,
            set,
            restart,
            start_from,
            overwrite,
            ..
        } => {
            let request = app::RunRequest {
                output: output.as_deref(),
                overrides: set,
                restart: restart.as_deref(),
                start_from: start_from.as_deref(),
                overwrite: *overwrite,
                petsc_options: &petsc_args,
            };
            app::run(case, &request, &world)
        }
        Command::Check { case, set, petsc } => app::check(case, set, petsc, &world),
        // Ran (and returned) before PETSc started.
        Command::Sweep { .. } => Ok(()),
    };
    if let Err(Error(msg, kind)) = result {
        let msg = biofilm::error::one_line(&msg);
        match kind {
            ErrorKind::Input => {
                // Every rank found the same problem: report once, stop cleanly.
                if rank == 0 {
                    eprintln!("error: {msg}");
                }
                drop(world);
                drop(petsc);
                std::process::exit(2);
            }
            ErrorKind::Interrupted => {
                if rank == 0 {
                    eprintln!("stopped: {msg}");
                }
                drop(world);
                drop(petsc);
                std::process::exit(biofilm::signals::EXIT_CHECKPOINTED);
            }
            ErrorKind::Runtime | ErrorKind::Internal => {
                eprintln!(
                    "error{}: {msg}",
                    if world.size() > 1 {
                        format!(" on rank {rank}")
                    } else {
                        String::new()
                    }
                );
                if world.size() > 1 {
                    petsc::abort_world(3);
                }
                drop(world);
                drop(petsc);
                std::process::exit(3);
            }
        }
    }
}

/// `biofilm sweep`: it starts runs as processes of their own (under mpirun),
/// so it starts neither MPI nor PETSc itself.
fn run_sweep(command: &Command) {
    let Command::Sweep {
        case,
        vary,
        set,
        output,
        jobs,
        ranks,
        overwrite,
        quiet,
        petsc,
    } = command
    else {
        return;
    };
    log::init(0, *quiet);
    let request = app::SweepRequest {
        case,
        vary,
        set,
        output: output.as_deref(),
        jobs: *jobs,
        ranks: *ranks,
        overwrite: *overwrite,
        petsc_options: petsc,
    };
    if let Err(Error(msg, kind)) = app::sweep(&request) {
        let msg = biofilm::error::one_line(&msg);
        let code = match kind {
            ErrorKind::Input => 2,
            ErrorKind::Interrupted => biofilm::signals::EXIT_CHECKPOINTED,
            ErrorKind::Runtime | ErrorKind::Internal => 3,
        };
        let label = if kind == ErrorKind::Interrupted {
            "stopped"
        } else {
            "error"
        };
        eprintln!("{label}: {msg}");
        std::process::exit(code);
    }
}

#[cfg(test)]
mod tests {
    use super::missing_cpu_features;

    #[test]
    fn a_cpu_without_the_builds_instructions_is_named() {
        assert!(missing_cpu_features(|_| true).is_empty());
        if cfg!(all(target_feature = "avx2", target_feature = "fma")) {
            assert_eq!(missing_cpu_features(|f| f != "fma"), vec!["fma"]);
            assert!(missing_cpu_features(|_| false).starts_with(&["avx2", "fma"]));
        }
    }
}
