//! The swarmlab binary: parses the command line and runs the chosen job.

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

use clap::Parser;
use swarmlab::cli::{CalibrateAction, Cli, Command, ConfigAction, TrialAction};

mod calibrate;
use swarmlab::config::{Config, ConfigError};
use swarmlab::trial::{run_headless, HeadlessOptions, Summary};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            if e.downcast_ref::<ConfigError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn print_summary(s: &Summary, out: &Path) {
    println!(
        "{}: final E {:.2} % (min {:.2} %), final KL {:.4}, {} ticks in {:.2} s (tick p50 {:.0} us, p99 {:.0} us)\nrecording: {}",
        s.name,
        s.final_ebar_pct,
        s.min_ebar_pct,
        s.final_kl,
        s.ticks,
        s.wall_time_s,
        s.tick_compute_us.p50,
        s.tick_compute_us.p99,
        out.display()
    );
}

fn serve(cfg: Config, out: Option<std::path::PathBuf>) -> anyhow::Result<()> {
    let station = swarmlab::station::StationHandle::start(cfg)?;
    eprintln!("station listening on {}", station.listen);
    let st = station.run_trial(out)?;
    station.shutdown();
    println!(
        "{}: {:?} after {} ticks, final E {:.2} % (arena), mean tracking error {:.3} m, min robot distance {:.3} m, robot-ticks outside arena {}, safety clamps {}, rx errors {}, tick latency p99 {:.0} us",
        st.name, st.state, st.tick, st.ebar_pct, st.mean_tracking_error_m, st.min_robot_distance_m,
        st.robot_ticks_outside_arena, st.safety_clamps, st.rx_errors, st.tick_latency_p99_us
    );
    if let Some(d) = &st.out_dir {
        println!("recording: {}", d.display());
    }
    if let Some(e) = st.error {
        anyhow::bail!("trial failed: {e}");
    }
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let progress = std::io::stderr().is_terminal();
    match cli.command {
        None => {
            // the default path: the station with its simulated robots on the default trial
            serve(Config::defaults()?, None)?;
        }
        Some(Command::Trial {
            action:
                TrialAction::Run {
                    scenario,
                    out,
                    set,
                    quiet: _,
                    robots: Some(k),
                },
        }) => {
            let mut set = set;
            set.push("station.mode=\"lockstep\"".into());
            set.push("station.listen=\"127.0.0.1:0\"".into());
            set.push(format!(
                "robots.ids=[{}]",
                (1..=k).map(|i| i.to_string()).collect::<Vec<_>>().join(",")
            ));
            set.push("robots.initial=[]".into());
            let cfg = Config::load(Some(&scenario), &set)?;
            serve(cfg, Some(out))?;
        }
        Some(Command::Serve {
            scenario,
            set,
            out,
            camera,
        }) => {
            let mut set = set;
            if let Some(c) = camera {
                set.push(format!("camera.source=\"{}\"", c.as_config()));
            }
            let cfg = Config::load(scenario.as_deref(), &set)?;
            serve(cfg, out)?;
        }
        Some(Command::Calibrate {
            action:
                CalibrateAction::Intrinsics {
                    images,
                    board,
                    cols,
                    rows,
                    square_m,
                    marker_m,
                    dictionary,
                    out,
                },
        }) => {
            let args = calibrate::IntrinsicsArgs {
                images,
                board,
                cols,
                rows,
                square_m,
                marker_m,
                dictionary,
                out,
            };
            calibrate::intrinsics(&args)?;
        }
        Some(Command::RobotSim {
            id,
            station,
            x,
            y,
            theta,
            lockstep,
            wheel_noise,
            latency_ms,
        }) => {
            let addr = std::net::ToSocketAddrs::to_socket_addrs(&station)?
                .next()
                .ok_or_else(|| anyhow::anyhow!("--station {station}: no address"))?;
            let cfg = Config::defaults()?;
            let mut opts = swarmlab::robot_sim::SimOptions::from_config(
                &cfg,
                id,
                addr,
                swarmlab::station::tracking_glue::Pose { x, y, theta },
                None,
            );
            opts.per_command = lockstep;
            opts.wheel_noise = wheel_noise;
            opts.latency_ms = latency_ms;
            let stop = std::sync::atomic::AtomicBool::new(false);
            swarmlab::robot_sim::run_sim_robot(opts, &stop);
        }
        Some(Command::Trial {
            action:
                TrialAction::Run {
                    scenario,
                    out,
                    set,
                    quiet,
                    robots: None,
                },
        }) => {
            let cfg = Config::load(Some(&scenario), &set)?;
            let s = run_headless(
                &cfg,
                &out,
                HeadlessOptions {
                    progress: progress && !quiet,
                },
            )?;
            print_summary(&s, &out);
        }
        Some(Command::Control { snapshot }) => {
            let text = std::fs::read_to_string(&snapshot).map_err(|e| ConfigError::Io {
                path: snapshot.display().to_string(),
                reason: e.to_string(),
            })?;
            let input = swarmlab::snapshot::parse(&text)?;
            let out = swarmlab::snapshot::evaluate(&input);
            println!("{}", serde_json::to_string(&out)?);
        }
        Some(Command::Bench {
            dim,
            mesh,
            agents,
            ticks,
            interaction,
            threads,
            bandwidth,
            json,
        }) => {
            let args = swarmlab::bench::BenchArgs {
                dim,
                mesh,
                agents,
                ticks,
                interaction: interaction.into(),
                threads,
                bandwidth,
            };
            let r = swarmlab::bench::run(&args)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "dim {} mesh {} agents {} threads {} ({}): tick p50 {:.0} us p99 {:.0} us; control p50 {:.0} us",
                    r.dim, r.mesh, r.agents, r.threads, r.interaction, r.tick_us.p50, r.tick_us.p99, r.control_us.p50
                );
            }
        }
        Some(Command::Config {
            action: ConfigAction::Check { file },
        }) => {
            Config::load(Some(&file), &[])?;
            println!("{}: ok", file.display());
        }
    }
    Ok(())
}
