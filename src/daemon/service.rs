//! The service around the daemon: readiness and watchdog notifications, config reload,
//! the once-a-second status lines, and the stop. Signals are turned into [`Control`]
//! messages by the caller (`dispwatch run`), so tests drive it directly. Every task here
//! selects on the daemon's stop token.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use tokio::sync::mpsc;

use super::{Daemon, DaemonError, Parts, StopToken};
use crate::capture::FrameSource;
use crate::config::Config;
use crate::pipeline::notify::Notifier;
use crate::pipeline::{Handle, PipelineOptions, Sample, ShutdownReport, SourceState};

/// What the service is told to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Control {
    /// Read the config file again (SIGHUP).
    Reload,
    /// Stop (SIGINT, SIGTERM).
    Shutdown,
}

/// How the service runs.
#[derive(Default)]
pub struct ServiceOptions {
    /// The file `Control::Reload` reads; `None` (the demo) makes reload a logged no-op.
    pub config_path: Option<PathBuf>,
    /// Where `READY=1`, `WATCHDOG=1`, `STATUS=` and `STOPPING=1` go.
    pub notifier: Option<Notifier>,
    /// Watchdog period (`WATCHDOG_USEC`): `WATCHDOG=1` is sent every half period while the
    /// tracker loop's heartbeat advances.
    pub watchdog: Option<Duration>,
    /// Print one line per target every `status_every` to standard output.
    pub print_status: bool,
    /// Period of the status lines (1 s by default).
    pub status_every: Option<Duration>,
    /// Test hooks.
    pub pipeline: PipelineOptions,
    /// Use this source instead of the config's (tests).
    pub source: Option<Box<dyn FrameSource>>,
    /// Called once the pipeline runs (tests).
    pub on_start: Option<Box<dyn FnOnce(Handle) + Send>>,
    /// The API's listener: with it the whole daemon runs (store, alarms, MQTT, API); without
    /// it only the pipeline (see [`Parts::listener`]).
    pub listener: Option<tokio::net::TcpListener>,
    /// `dispwatch demo` (see [`Parts::demo`]).
    pub demo: bool,
}

fn status_line(h: &Handle) -> String {
    let s = h.source_status();
    match s.state {
        SourceState::Up => format!("{}: up, {:.1} frames/s", s.description, s.fps),
        SourceState::Starting => format!("{}: starting", s.description),
        SourceState::Ended => format!("{}: ended", s.description),
        SourceState::Down => format!(
            "{}: down ({})",
            s.description,
            s.reason.as_deref().unwrap_or("unknown")
        ),
    }
}

/// One line per target: displacement (mm when scaled), status, frame rate, drops, and why
/// the sample is not ok when it is not.
pub fn target_lines(h: &Handle) -> Vec<String> {
    let src = h.source_status();
    let c = h.counters();
    let batch = h.latest().borrow().clone();
    let names = h.targets();
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let s = batch.as_ref().and_then(|b| b.samples.get(i));
            let state = match src.state {
                SourceState::Up => format!("{:6.1} fps", src.fps),
                other => format!("source {other:?}").to_lowercase(),
            };
            target_line(name, s, &state, c.dropped)
        })
        .collect()
}

/// One target's line of [`target_lines`].
fn target_line(name: &str, s: Option<&Sample>, state: &str, dropped: u64) -> String {
    let disp = match s {
        Some(s) => match (s.dx_mm, s.dy_mm) {
            (Some(x), Some(y)) => {
                format!("dx {x:+9.4} mm  dy {y:+9.4} mm  {:<7}", s.status.name())
            }
            _ => format!(
                "dx {:+9.3} px  dy {:+9.3} px  {:<7}",
                s.dx_px,
                s.dy_px,
                s.status.name()
            ),
        },
        None => format!("{:<42}", "no sample yet"),
    };
    let why = match s {
        Some(s) if !s.quality.doubts.is_empty() => format!("  why: {}", s.quality.doubts),
        _ => String::new(),
    };
    format!(
        "{name:<12} {disp} {state}  dropped {dropped}  frame {}{why}",
        s.map(|s| s.frame_index).unwrap_or(0)
    )
}

/// Runs the daemon until `Control::Shutdown` (or the control channel closes), then stops it
/// in order within `[pipeline] shutdown_deadline_s` (see [`Daemon::stop`]).
pub async fn run(
    cfg: Config,
    mut opts: ServiceOptions,
    mut control: mpsc::Receiver<Control>,
) -> Result<ShutdownReport, DaemonError> {
    let parts = Parts {
        listener: opts.listener.take(),
        source: opts.source.take(),
        pipeline: std::mem::take(&mut opts.pipeline),
        config_path: opts.config_path.clone(),
        demo: opts.demo,
    };
    let mut daemon = Daemon::start(&cfg, parts).await?;
    let handle = daemon.pipeline().clone();
    if let Some(f) = opts.on_start.take() {
        f(handle.clone());
    }
    let notifier = opts.notifier.take().map(std::sync::Arc::new);
    let stop = daemon.stop_token();

    // READY=1 once the source is open or known down; then STATUS= on every state change.
    if let Some(n) = notifier.clone() {
        let h = handle.clone();
        daemon.adopt(until_stop(stop.clone(), async move {
            let mut rx = h.watch_source();
            let _ = rx.wait_for(|s| s.state != SourceState::Starting).await;
            n.ready(&status_line(&h));
            let mut last = rx.borrow().state;
            while rx.changed().await.is_ok() {
                let now = rx.borrow().state;
                if now != last {
                    n.status(&status_line(&h));
                    last = now;
                }
            }
        }));
    }

    // The watchdog is fed from the tracker loop's heartbeat: no beat, no WATCHDOG=1, and
    // systemd restarts a hung daemon. A lost camera keeps the loop beating.
    if let (Some(n), Some(period)) = (notifier.clone(), opts.watchdog) {
        let h = handle.clone();
        daemon.adopt(until_stop(stop.clone(), async move {
            let mut tick = tokio::time::interval(period / 2);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut last = None;
            loop {
                tick.tick().await;
                let beats = h.heartbeat();
                if last != Some(beats) {
                    n.watchdog();
                    last = Some(beats);
                } else {
                    tracing::error!(
                        age_s = h.heartbeat_age().as_secs_f64(),
                        "tracker loop has not turned since the last watchdog check"
                    );
                }
            }
        }));
    }

    if opts.print_status {
        let h = handle.clone();
        let every = opts.status_every.unwrap_or(Duration::from_secs(1));
        daemon.adopt(until_stop(stop.clone(), async move {
            let mut tick = tokio::time::interval(every);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tick.tick().await;
                let lines = target_lines(&h);
                let mut out = std::io::stdout().lock();
                for l in lines {
                    // A closed stdout must not stop the daemon.
                    let _ = writeln!(out, "{l}");
                }
                let _ = out.flush();
            }
        }));
    }

    let mut running = cfg;
    while let Some(cmd) = control.recv().await {
        match cmd {
            Control::Shutdown => break,
            Control::Reload => {
                let Some(path) = opts.config_path.as_ref() else {
                    tracing::warn!("reload asked, but there is no config file (demo): ignored");
                    continue;
                };
                match Config::load(path) {
                    Err(e) => {
                        tracing::error!(error = %e, "reload refused, the running config stays");
                        if let Some(n) = &notifier {
                            n.status(&format!("reload refused: {e}"));
                        }
                    }
                    Ok(new) => match daemon.reload(&running, &new).await {
                        Ok(r) => {
                            tracing::info!(source_restarted = r.source_restarted,
                                needs_restart = ?r.needs_restart, "config reloaded");
                            running = new;
                        }
                        Err(e) => tracing::error!(error = %e, "reload failed"),
                    },
                }
            }
        }
    }

    if let Some(n) = &notifier {
        n.stopping();
    }
    tracing::info!(
        deadline_s = running.pipeline.shutdown_deadline_s,
        "stopping"
    );
    let report = daemon.stop().await;
    let c = report.pipeline.counters;
    tracing::info!(
        clean = report.pipeline.clean,
        produced = c.produced,
        tracked = c.tracked,
        dropped = c.dropped,
        lagged = c.lagged,
        elapsed_s = report.elapsed.as_secs_f64(),
        "stopped"
    );
    if !report.late.is_empty() {
        tracing::warn!(late = ?report.late, "parts did not stop within the deadline; exiting anyway");
    }
    Ok(report.pipeline)
}

/// Runs `task` until it ends or the daemon stops.
fn until_stop(
    stop: StopToken,
    task: impl std::future::Future<Output = ()> + Send + 'static,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        tokio::select! {
            () = task => {}
            () = stop.stopped() => {}
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::SampleQuality;
    use crate::track::{Doubts, Status};

    fn sample(status: Status, doubts: Doubts) -> Sample {
        Sample {
            frame_index: 42,
            source_time_s: 1.4,
            wall_time_ms: 0,
            target: 0,
            name: "span-1".into(),
            dx_px: 0.5,
            dy_px: -0.25,
            dx_mm: Some(0.125),
            dy_mm: Some(-0.0625),
            status,
            quality: SampleQuality {
                doubts,
                ..Default::default()
            },
        }
    }

    #[test]
    fn a_target_line_says_why_a_sample_is_not_ok_and_nothing_when_it_is() {
        let ok = target_line(
            "span-1",
            Some(&sample(Status::Ok, Doubts::NONE)),
            "30.0 fps",
            0,
        );
        assert_eq!(
            ok,
            "span-1       dx   +0.1250 mm  dy   -0.0625 mm  ok      30.0 fps  dropped 0  frame 42"
        );
        let s = sample(Status::Suspect, Doubts::PERIOD | Doubts::IMPRECISE);
        let line = target_line("span-1", Some(&s), "30.0 fps", 3);
        assert!(
            line.ends_with("dropped 3  frame 42  why: period+imprecise"),
            "{line}"
        );
        let none = target_line("pier", None, "source down", 0);
        assert!(none.starts_with("pier         no sample yet"), "{none}");
        assert!(!none.contains("why"), "{none}");
    }
}
