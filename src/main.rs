//! The swarmlab binary: parses the command line and dispatches to the subcommand's file in
//! `commands/`. Exit status 2 means bad input (a configuration error naming its key).

use std::process::ExitCode;

use clap::Parser;
use swarmlab::config::ConfigError;
use swarmlab::obs::logging::LogOptions;

mod commands;

use commands::cli::{CalibrateAction, Cli, Command, ConfigAction, LinkAction};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            let bad_sweep = e
                .downcast_ref::<swarmlab::sweep::SweepError>()
                .is_some_and(|s| s.is_bad_input());
            let refused = e
                .downcast_ref::<swarmlab::headless::TrialError>()
                .is_some_and(|t| t.is_bad_input());
            if e.downcast_ref::<ConfigError>().is_some() || bad_sweep || refused {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let log = LogOptions {
        level: cli.log_level.clone(),
        format: cli.log_format,
    };
    match cli.command {
        None => commands::serve::default(&log),
        Some(Command::Serve(a)) => commands::serve::run(&a, &log),
        Some(Command::Trial { action }) => commands::trial::run(action, &log),
        Some(Command::Control { snapshot }) => {
            commands::logging::init_from_env(&log)?;
            commands::control::run(&snapshot)
        }
        Some(Command::Bench(a)) => {
            commands::logging::init_from_env(&log)?;
            commands::bench::run(&a)
        }
        Some(Command::RobotSim(a)) => commands::robot_sim::run(&a, &log),
        Some(Command::Link {
            action: LinkAction::Key(a),
        }) => commands::link::key(&a, &log),
        Some(Command::Calibrate {
            action: CalibrateAction::Intrinsics(args),
        }) => {
            commands::logging::init_from_env(&log)?;
            commands::calibrate_intrinsics::intrinsics(&args)
        }
        Some(Command::Calibrate {
            action: CalibrateAction::Motors(args),
        }) => commands::calibrate_motors::run(&args, &log),
        Some(Command::Sweep(cmd)) => commands::sweep::run(cmd, &log),
        Some(Command::Config {
            action: ConfigAction::Check { file },
        }) => {
            commands::logging::init_from_env(&log)?;
            commands::config::check(&file)
        }
    }
}
