//! The service around the pipeline: readiness and watchdog notifications, config reload,
//! the once-a-second status lines, and shutdown within a deadline. Signals are turned into
//! [`Control`] messages by the caller (`dispwatch run`), so tests drive it directly.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use tokio::sync::mpsc;

use super::notify::Notifier;
use super::{
    open_source, start_with, Handle, PipelineError, PipelineOptions, ShutdownReport, SourceState,
};
use crate::capture::FrameSource;
use crate::config::Config;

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
    /// Called once the pipeline runs (tests, and the HTTP server once it lands).
    pub on_start: Option<Box<dyn FnOnce(Handle) + Send>>,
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

/// One line per target: displacement (mm when scaled), status, frame rate, drops.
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
            let state = match src.state {
                SourceState::Up => format!("{:6.1} fps", src.fps),
                other => format!("source {other:?}").to_lowercase(),
            };
            format!(
                "{name:<12} {disp} {state}  dropped {}  frame {}",
                c.dropped,
                s.map(|s| s.frame_index).unwrap_or(0)
            )
        })
        .collect()
}

/// Runs the daemon until `Control::Shutdown` (or the control channel closes).
pub async fn run(
    cfg: Config,
    mut opts: ServiceOptions,
    mut control: mpsc::Receiver<Control>,
) -> Result<ShutdownReport, PipelineError> {
    let deadline = Duration::from_secs_f64(cfg.pipeline.shutdown_deadline_s);
    let source = opts.source.take().unwrap_or_else(|| open_source(&cfg));
    tracing::info!(source = %source.describe(), targets = cfg.targets.len(),
        ring = cfg.pipeline.ring_capacity, policy = cfg.pipeline.drop_policy.name(), "starting");
    let handle = start_with(&cfg, source, std::mem::take(&mut opts.pipeline))?;
    if let Some(f) = opts.on_start.take() {
        f(handle.clone());
    }
    let notifier = opts.notifier.take().map(std::sync::Arc::new);
    let mut tasks = Vec::new();

    // READY=1 once the source is open or known down; then STATUS= on every state change.
    if let Some(n) = notifier.clone() {
        let h = handle.clone();
        tasks.push(tokio::spawn(async move {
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
        tasks.push(tokio::spawn(async move {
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
        tasks.push(tokio::spawn(async move {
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
                    // Reopening a source joins its thread: keep that off the async workers.
                    Ok(new) => match tokio::task::spawn_blocking({
                        let h = handle.clone();
                        move || h.reload(new)
                    })
                    .await
                    .unwrap_or_else(|e| {
                        Err(PipelineError::Thread {
                            thread: "reload",
                            reason: e.to_string(),
                        })
                    }) {
                        Ok(r) => {
                            tracing::info!(source_restarted = r.source_restarted,
                                needs_restart = ?r.needs_restart, "config reloaded");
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
    tracing::info!(deadline_s = deadline.as_secs_f64(), "stopping");
    let report = handle.shutdown(deadline).await;
    for t in tasks {
        t.abort();
    }
    let c = report.counters;
    tracing::info!(
        clean = report.clean,
        produced = c.produced,
        tracked = c.tracked,
        dropped = c.dropped,
        lagged = c.lagged,
        "stopped"
    );
    if !report.clean {
        tracing::warn!("threads did not stop within the deadline; exiting anyway");
    }
    Ok(report)
}
