//! The capture thread: opens the source, paces it, pushes frames into the ring, and when the
//! source fails reports it down with the reason and reopens it with capped exponential
//! backoff. It never ends because of the source; only the stop signal ends it.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde::Serialize;
use tokio::sync::watch;

use super::ring::{Pushed, Ring};
use super::stop::StopSignal;
use super::validate::FrameCheck;
use crate::capture::backoff::Backoff;
use crate::capture::settings::Pace;
use crate::capture::{CapturedFrame, FrameSource, SourceError};
use crate::track::Frame;

/// Whether frames are coming.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceState {
    /// Not opened yet, or opened but no valid frame yet.
    Starting,
    /// Delivering frames.
    Up,
    /// Failed; being retried (see `reason`). Stays down after a reopen until the first
    /// valid frame comes.
    Down,
    /// A replay reached its end (no loop): no more frames will come.
    Ended,
}

/// The source as subscribers see it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SourceStatus {
    pub state: SourceState,
    /// `synthetic 1280x720 @ 30 fps`, `v4l2 /dev/video0`, ...
    pub description: String,
    /// Why it is down (the last error), `None` when up.
    pub reason: Option<String>,
    /// When the state last changed, ms since the Unix epoch.
    pub since_ms: i64,
    /// Frames per second measured over the last second.
    pub fps: f64,
    /// Times the source was reopened after a failure.
    pub restarts: u64,
    /// Frame size, px (0 until known).
    pub width: usize,
    pub height: usize,
    /// Why the latest invalid frame was rejected (wrong size, all zeros, undecodable file),
    /// `None` until one is; kept after the source recovers. Counted in `Counters::invalid`.
    pub last_invalid: Option<String>,
    /// When the latest invalid frame came, ms since the Unix epoch.
    pub last_invalid_ms: Option<i64>,
    /// The source's own report after its latest open (camera controls, warnings, clock).
    pub report: crate::capture::SourceReport,
}

impl SourceStatus {
    pub(crate) fn starting(description: String) -> Self {
        Self {
            state: SourceState::Starting,
            description,
            reason: None,
            since_ms: unix_ms(SystemTime::now()),
            fps: 0.0,
            restarts: 0,
            width: 0,
            height: 0,
            last_invalid: None,
            last_invalid_ms: None,
            report: Default::default(),
        }
    }
}

/// A frame in the ring.
#[derive(Clone, Debug)]
pub(crate) struct RingFrame {
    pub frame: Arc<Frame>,
    pub frame_index: u64,
    pub source_time_s: f64,
    pub wall_time_ms: i64,
    /// When the frame was taken on the alarms' clock, ms since the Unix epoch
    /// ([`EventClock`]): the wall clock, except in a fast replay.
    pub event_time_ms: i64,
    pub arrived: Instant,
}

/// The time line alarms run on. A live camera and a real-time replay deliver frames as they
/// are taken, so a frame's time is the wall clock when it arrives. A replay paced `fast`
/// (a recording, or the synthetic scene, stamped `index / fps`) delivers them as fast as the
/// tracker takes them: there the frames' own clock, from the wall time of the open's first
/// frame, is the time, so a hold of 0.5 s or a rate in mm/s means the same in a fast replay
/// as it did when the recording was made. Monotonic across reopens.
#[derive(Clone, Debug, Default)]
pub(crate) struct EventClock {
    /// The recording's clock at the open's first frame: (event ms, source s).
    anchor: Option<(i64, f64)>,
    last_ms: Option<i64>,
}

impl EventClock {
    /// A new open: the next recorded frame anchors the clock again.
    pub fn reopen(&mut self) {
        self.anchor = None;
    }

    /// The event time of a frame that arrived at `wall_ms` with source clock `source_s`;
    /// `recorded` for a fast replay (see [`EventClock`]).
    pub fn stamp(&mut self, recorded: bool, wall_ms: i64, source_s: f64) -> i64 {
        if !recorded {
            self.last_ms = Some(wall_ms);
            return wall_ms;
        }
        let floor = self.last_ms.map_or(wall_ms, |l| l.max(wall_ms));
        if !source_s.is_finite() {
            self.last_ms = Some(floor);
            return floor;
        }
        let (a_ms, a_s) = *self.anchor.get_or_insert((floor, source_s));
        let ahead_s = source_s - a_s;
        let t = if ahead_s >= 0.0 {
            // (At most about 30 years ahead: no overflow whatever the source says.)
            a_ms.saturating_add((ahead_s.min(1e9) * 1000.0).round() as i64)
        } else {
            // The source's clock went back (a loop that restarts it): anchor again.
            self.anchor = Some((floor, source_s));
            floor
        };
        let t = self.last_ms.map_or(t, |l| t.max(l));
        self.last_ms = Some(t);
        t
    }
}

pub(crate) fn unix_ms(t: SystemTime) -> i64 {
    t.duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as i64)
        .unwrap_or(0)
}

/// Capture-thread settings.
#[derive(Clone, Debug)]
pub(crate) struct CaptureOptions {
    pub stall_timeout: Duration,
    pub retry_initial: Duration,
    pub retry_max: Duration,
    /// `SCHED_FIFO` priority of the thread (0 = default scheduler).
    pub realtime_priority: u8,
}

pub(crate) struct Capture {
    pub source: Box<dyn FrameSource>,
    pub ring: Arc<Ring<RingFrame>>,
    pub status: Arc<watch::Sender<SourceStatus>>,
    pub stop: StopSignal,
    pub opts: CaptureOptions,
    /// Shared so frame indices continue when the source is replaced on reload.
    pub next_index: Arc<AtomicU64>,
    /// Frames rejected before the ring (never part of the ring's `produced`).
    pub invalid: Arc<AtomicU64>,
}

fn guarded<T>(what: &str, f: impl FnOnce() -> Result<T, SourceError>) -> Result<T, SourceError> {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|p| {
        let msg = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into());
        Err(SourceError::Read {
            what: what.to_string(),
            reason: format!("the source panicked: {msg}"),
        })
    })
}

impl Capture {
    fn set(&self, f: impl FnOnce(&mut SourceStatus)) {
        self.status.send_modify(f);
    }

    fn down(&self, e: &SourceError, restarts: u64) {
        tracing::warn!(source = %self.source.describe(), error = %e, "source down");
        let reason = e.to_string();
        self.set(|s| {
            if s.state != SourceState::Down || s.reason.as_deref() != Some(&reason) {
                s.since_ms = unix_ms(SystemTime::now());
            }
            s.state = SourceState::Down;
            s.reason = Some(reason);
            s.fps = 0.0;
            s.restarts = restarts;
        });
    }

    fn invalid_frame(&self, reason: String) {
        let n = self.invalid.fetch_add(1, Ordering::Relaxed) + 1;
        // Logged sparsely: a camera sending garbage at 60 frames/s must not flood the journal.
        if n.is_power_of_two() {
            tracing::warn!(source = %self.source.describe(), %reason, invalid_total = n, "invalid frame");
        }
        self.set(|s| {
            s.last_invalid = Some(reason);
            s.last_invalid_ms = Some(unix_ms(SystemTime::now()));
        });
    }

    /// Runs until the stop signal.
    pub(crate) fn run(mut self) {
        super::priority::apply(self.opts.realtime_priority, "capture");
        let what = self.source.describe();
        let mut backoff = Backoff::new(self.opts.retry_initial, self.opts.retry_max);
        let mut restarts = 0u64;
        let mut opened_once = false;
        let mut event_clock = EventClock::default();
        'outer: while !self.stop.is_stopped() {
            let info = match guarded(&what, || self.source.open()) {
                Ok(info) => info,
                Err(e) => {
                    self.down(&e, restarts);
                    if self.stop.wait(backoff.failure()) {
                        break;
                    }
                    restarts += 1;
                    continue;
                }
            };
            if opened_once {
                tracing::info!(source = %what, "source reopened");
            }
            opened_once = true;
            // The state turns up with the first valid frame, not at open: a source that opens
            // but delivers nothing (or only garbage) must not look healthy in between.
            let report = self.source.report();
            let recorded = info.pace == Pace::Fast && report.clock == Some("frame-index");
            event_clock.reopen();
            self.set(|s| {
                s.width = info.width;
                s.height = info.height;
                s.restarts = restarts;
                s.report = report;
            });
            let mut check = FrameCheck::new((info.width, info.height));
            let mut delivering = false;
            let mut pace_base: Option<(Instant, f64)> = None;
            let mut last_frame = Instant::now();
            // Short polls keep the thread responsive to the stop signal; the stall verdict
            // comes from the time since the last valid frame.
            let poll = self.opts.stall_timeout.min(Duration::from_millis(250));
            let mut window = (Instant::now(), 0u32);
            loop {
                if self.stop.is_stopped() {
                    break 'outer;
                }
                let got: Result<Option<CapturedFrame>, SourceError> =
                    guarded(&what, || self.source.next_frame(poll));
                let got = match got {
                    Ok(Some(f)) => match check.check(&f.frame) {
                        Ok(()) => Ok(Some(f)),
                        Err(bad) => Err(SourceError::BadFrame {
                            what: what.clone(),
                            reason: bad.to_string(),
                        }),
                    },
                    other => other,
                };
                let f = match got {
                    Ok(Some(f)) => f,
                    Ok(None) => {
                        tracing::info!(source = %what, "end of input");
                        self.source.close();
                        self.set(|s| {
                            s.state = SourceState::Ended;
                            s.reason = Some("end of input".into());
                            s.since_ms = unix_ms(SystemTime::now());
                            s.fps = 0.0;
                        });
                        // Nothing more will come; wait for the stop.
                        while !self.stop.wait(Duration::from_secs(3600)) {}
                        break 'outer;
                    }
                    Err(SourceError::BadFrame { reason, .. })
                        if last_frame.elapsed() < self.opts.stall_timeout =>
                    {
                        self.invalid_frame(reason);
                        continue;
                    }
                    Err(SourceError::Stalled { .. })
                        if last_frame.elapsed() < self.opts.stall_timeout =>
                    {
                        continue;
                    }
                    Err(e) => {
                        let e = match e {
                            SourceError::Stalled { what, .. } => SourceError::Stalled {
                                what,
                                seconds: last_frame.elapsed().as_secs_f64(),
                            },
                            SourceError::BadFrame { what, reason } => {
                                let seconds = last_frame.elapsed().as_secs_f64();
                                self.invalid_frame(reason.clone());
                                SourceError::Read {
                                    what,
                                    reason: format!("no valid frame for {seconds:.1} s: {reason}"),
                                }
                            }
                            e => e,
                        };
                        self.source.close();
                        self.down(&e, restarts);
                        if self.stop.wait(backoff.failure()) {
                            break 'outer;
                        }
                        restarts += 1;
                        continue 'outer;
                    }
                };
                if !delivering {
                    delivering = true;
                    self.set(|s| {
                        s.state = SourceState::Up;
                        s.reason = None;
                        s.since_ms = unix_ms(SystemTime::now());
                        s.width = f.frame.width();
                        s.height = f.frame.height();
                    });
                }
                backoff.success();
                last_frame = Instant::now();
                if info.pace == Pace::Realtime {
                    match pace_base {
                        None => pace_base = Some((Instant::now(), f.source_time_s)),
                        Some((t0, s0)) => {
                            let ahead = f.source_time_s - s0;
                            let due = t0 + Duration::from_secs_f64(ahead.max(0.0));
                            let now = Instant::now();
                            if due > now {
                                if self.stop.wait_until(due) {
                                    break 'outer;
                                }
                            } else if now - due > Duration::from_secs(1) {
                                // Far behind (the ring blocked, the machine stalled): restart
                                // the pacing clock instead of bursting to catch up.
                                pace_base = Some((now, f.source_time_s));
                            }
                        }
                    }
                }
                let wall_time_ms = unix_ms(SystemTime::now());
                let item = RingFrame {
                    frame: f.frame,
                    frame_index: self.next_index.fetch_add(1, Ordering::Relaxed),
                    source_time_s: f.source_time_s,
                    wall_time_ms,
                    event_time_ms: event_clock.stamp(recorded, wall_time_ms, f.source_time_s),
                    arrived: Instant::now(),
                };
                if self.ring.push(item) == Pushed::Closed {
                    break 'outer;
                }
                window.1 += 1;
                let el = window.0.elapsed();
                if el >= Duration::from_secs(1) {
                    let fps = window.1 as f64 / el.as_secs_f64();
                    self.set(|s| s.fps = fps);
                    window = (Instant::now(), 0);
                }
            }
        }
        self.source.close();
    }
}

#[cfg(test)]
mod tests {
    use super::EventClock;

    #[test]
    fn live_frames_keep_the_wall_clock() {
        let mut c = EventClock::default();
        assert_eq!(c.stamp(false, 1_000, 55.0), 1_000);
        assert_eq!(c.stamp(false, 1_040, 0.0), 1_040);
    }

    #[test]
    fn a_fast_replay_follows_the_recordings_clock_and_never_goes_back() {
        let mut c = EventClock::default();
        // 30 frames/s of recording delivered 10 ms apart: the recording's 33.3 ms steps.
        let t: Vec<i64> = (0..4)
            .map(|k| c.stamp(true, 5_000 + 10 * k, k as f64 / 30.0))
            .collect();
        assert_eq!(t, vec![5_000, 5_033, 5_067, 5_100]);
        // A reopen starts the source clock again: the time goes on from the latest stamp.
        c.reopen();
        assert_eq!(c.stamp(true, 5_040, 0.0), 5_100);
        assert_eq!(c.stamp(true, 5_050, 1.0), 6_100);
        // A clock that goes back is held, then anchored again below its anchor.
        assert_eq!(c.stamp(true, 5_060, 0.5), 6_100);
        assert_eq!(c.stamp(true, 5_061, -1.0), 6_100);
        assert_eq!(c.stamp(true, 5_062, 0.0), 7_100);
        // A clock that says nothing usable, or absurdly far: no step back, no overflow.
        assert_eq!(c.stamp(true, 5_070, f64::NAN), 7_100);
        assert!(c.stamp(true, 5_080, 1e300) > 7_100);
        // Live frames: the wall clock.
        assert_eq!(c.stamp(false, 5_090, 3.0), 5_090);
    }
}
