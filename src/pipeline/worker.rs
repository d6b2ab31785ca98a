//! The tracker worker thread: pops frames from the ring, drives one [`Tracker`] (which keeps
//! its pyramids and buffers across frames), turns each frame into one sample per target and
//! publishes the batch. It beats a heartbeat on every loop turn, frames or not, so the
//! systemd watchdog sees the loop alive while a camera is lost.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::capture::RingFrame;
use super::fanout::Fanout;
use super::ring::{Popped, Ring};
use super::sample::{CameraSample, Sample, SampleBatch, SampleQuality};
use super::settings::{DropPolicy, Settings};
use super::stop::StopSignal;
use crate::track::{
    Frame, FramePixels, Roi, Status, TrackParams, Tracker, TrackerSample, Untextured,
    RETRY_SETUP_FRAMES,
};

/// How long the worker waits for a frame before beating anyway.
pub(crate) const IDLE_BEAT: Duration = Duration::from_millis(200);

/// What the worker tracks: the part of the config a reload may change without touching the
/// source.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct TrackSetup {
    pub names: Vec<Arc<str>>,
    pub rois: Vec<Roi>,
    /// Reference regions (`reference_roi` or `[[reference]]`), in order.
    pub references: Vec<Roi>,
    pub params: TrackParams,
    /// `[scale]` as `analyze --calibration` applies it (scale, lens, plane).
    pub calibration: Option<crate::calib::Calibration>,
    pub reselect_after_lost_frames: u32,
}

impl TrackSetup {
    pub(crate) fn from_settings(cfg: &Settings) -> Self {
        Self {
            names: cfg
                .targets
                .iter()
                .map(|t| Arc::from(t.name.as_str()))
                .collect(),
            rois: cfg.targets.iter().map(|t| t.roi()).collect(),
            references: cfg.reference_rois(),
            // Inter-coded (or unknown) frames: each sample's sigma carries the motion vectors'
            // rounding (docs/tracker.md, "Noise").
            params: crate::track::TrackParams {
                inter_coded: crate::capture::source::expected_coding(&cfg.source).may_be_inter(),
                ..cfg.track_params()
            },
            calibration: cfg.scale.calibration(),
            reselect_after_lost_frames: cfg.pipeline.reselect_after_lost_frames,
        }
    }
}

pub(crate) enum WorkerCommand {
    Setup(TrackSetup),
}

/// Proof of life of the tracker loop.
#[derive(Debug)]
pub(crate) struct Heartbeat {
    epoch: Instant,
    beats: AtomicU64,
    last_us: AtomicU64,
}

impl Heartbeat {
    pub(crate) fn new() -> Self {
        Self {
            epoch: Instant::now(),
            beats: AtomicU64::new(0),
            last_us: AtomicU64::new(0),
        }
    }

    fn beat(&self) {
        self.last_us
            .store(self.epoch.elapsed().as_micros() as u64, Ordering::Relaxed);
        self.beats.fetch_add(1, Ordering::Release);
    }

    pub(crate) fn beats(&self) -> u64 {
        self.beats.load(Ordering::Acquire)
    }

    pub(crate) fn age(&self) -> Duration {
        let last = Duration::from_micros(self.last_us.load(Ordering::Relaxed));
        self.epoch.elapsed().saturating_sub(last)
    }
}

/// Figures the worker keeps beside the ring's counters.
#[derive(Debug, Default)]
pub(crate) struct WorkerStats {
    pub tracker_errors: AtomicU64,
    pub reselections: AtomicU64,
    pub setups: AtomicU64,
    pub last_error: Mutex<Option<String>>,
}

/// Pixels sampled per region by [`frame_digest`] (a grid of side `DIGEST_GRID`).
const DIGEST_GRID: usize = 8;

/// FNV-1a over an 8x8 grid of pixels in each target and reference region: 64 reads per
/// region (well under a microsecond for a few targets), enough to tell a frozen source
/// (the same buffer again) from a live one, whose sensor noise changes the grey levels.
pub fn frame_digest(frame: &crate::track::Frame, rois: &[Roi], references: &[Roi]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let (w, hgt) = (frame.width(), frame.height());
    for r in rois.iter().chain(references) {
        for j in 0..DIGEST_GRID {
            let y = r.y as usize + (r.h as usize * (2 * j + 1)) / (2 * DIGEST_GRID);
            for i in 0..DIGEST_GRID {
                let x = r.x as usize + (r.w as usize * (2 * i + 1)) / (2 * DIGEST_GRID);
                if x < w && y < hgt {
                    h = (h ^ u64::from(frame.get(x, y).to_bits())).wrapping_mul(0x0100_0000_01b3);
                }
            }
        }
    }
    h
}

pub(crate) struct Worker {
    pub ring: Arc<Ring<RingFrame>>,
    pub fanout: Arc<Fanout>,
    pub setup: TrackSetup,
    pub commands: Receiver<WorkerCommand>,
    pub stop: StopSignal,
    pub heartbeat: Arc<Heartbeat>,
    pub stats: Arc<WorkerStats>,
    /// Test and benchmark hook: extra time spent per frame (an artificially slow tracker).
    pub throttle: Duration,
    /// Test hook: extra time every setup waits before it starts (an artificially slow setup).
    pub setup_delay: Duration,
    /// `SCHED_FIFO` priority of the thread (0 = default scheduler).
    pub realtime_priority: u8,
}

/// Per-target continuity across tracker rebuilds (reload, reselection).
#[derive(Clone, Copy, Debug)]
struct TargetState {
    /// Added to the tracker's displacement (the displacement at the last rebuild), px.
    offset: (f64, f64),
    /// Latest published displacement, px.
    last: (f64, f64),
    /// Latest displacement with status ok or suspect, px.
    last_good: (f64, f64),
    /// Lost samples in a row, counting across tracker swaps (reset by a reselection).
    lost_run: u32,
    /// The latest sample was lost.
    lost_now: bool,
}

impl TargetState {
    fn zero() -> Self {
        Self {
            offset: (0.0, 0.0),
            last: (0.0, 0.0),
            last_good: (0.0, 0.0),
            lost_run: 0,
            lost_now: false,
        }
    }
}

/// Most bytes of frames the worker holds while its first tracker is being set up: frames that
/// arrive meanwhile are tracked, in order, once it is ready. Beyond this the worker stops
/// taking frames and the ring's policy applies (block: the source waits; drop-oldest: counted
/// drops). 128 MiB is 15 frames of 4K, 64 of 1080p (8-bit).
const BACKLOG_BYTES: usize = 128 << 20;

/// How often the worker looks for a finished setup while it holds frames for it.
const SETUP_POLL: Duration = Duration::from_millis(2);

/// Bytes of pixels a frame holds.
fn frame_bytes(frame: &Frame) -> usize {
    let per_px = match frame.pixels() {
        FramePixels::U8(_) => 1,
        FramePixels::U16(_) => 2,
    };
    frame.width() * frame.height() * per_px
}

/// A tracker being built on its own thread, and what the worker adopts with it.
struct Pending {
    setup: TrackSetup,
    /// Per-target states for the new tracker, fixed at the frame it is built on.
    targets: Vec<TargetState>,
    result: Receiver<Result<Tracker, String>>,
}

/// What the next tracker build is for.
enum Rebuild {
    /// Nothing to build.
    No,
    /// The same setup, new feature points (start, reselection, frame size change).
    Again,
    /// A reloaded setup (boxed: it carries the lens model and plane).
    Reload(Box<TrackSetup>),
}

/// What tracking one frame asks of the loop.
enum Tracked {
    Ok,
    /// A target was lost long enough: choose feature points again.
    Reselect,
    /// The frame size changed: the tracker is unusable, start over.
    SizeChanged,
}

/// What the loop carries from turn to turn.
struct Run {
    tracker: Option<Tracker>,
    targets: Vec<TargetState>,
    out: Vec<TrackerSample>,
    /// At most one setup runs at a time.
    pending: Option<Pending>,
    rebuild: Rebuild,
    /// Frames popped while no tracker was ready, oldest first, with the time each was
    /// popped. They are held in the ring's books (popped, not done) until tracked.
    backlog: VecDeque<(RingFrame, Instant)>,
    backlog_bytes: usize,
    /// Where setups are sent (the helper thread ends when this is dropped).
    helper: Option<Sender<SetupJob>>,
    /// Per target: set aside by the tracker ([`Untextured::Lost`]) as last seen.
    set_aside: Vec<bool>,
    /// Setups failed in a row (a reference region in the dark): each waits longer before the
    /// next ([`setup_backoff_frames`]), so that a scene that cannot be set up for hours does
    /// not keep a core busy building setups that fail.
    failed_setups: u32,
    /// Frames still to pass before the next setup starts.
    setup_wait: u32,
    /// Why the last setup failed (repeated for the frames that wait untracked).
    last_setup_error: Option<String>,
}

/// Frames a setup waits after `failed` setups in a row have failed: none after one (a
/// passing failure), then 1, 3, 7, ... up to 63 (about 2 s at 30 frames/s).
fn setup_backoff_frames(failed: u32) -> u32 {
    (1u32 << failed.saturating_sub(1).min(6)) - 1
}

/// What the status shows while targets are set aside (`None` when none is).
fn set_aside_note(t: &Tracker, names: &[Arc<str>]) -> Option<String> {
    let parts: Vec<String> = t
        .unset_targets()
        .map(|(i, _, e)| {
            let name = names.get(i).map_or("?", |n| &**n);
            format!("target '{name}': {e}")
        })
        .collect();
    (!parts.is_empty()).then(|| {
        format!(
            "{}; its samples are lost until it can be set up (tried again every {RETRY_SETUP_FRAMES} frames)",
            parts.join("; ")
        )
    })
}

/// One tracker setup for the helper thread.
struct SetupJob {
    frame: Arc<Frame>,
    rois: Vec<Roi>,
    references: Vec<Roi>,
    params: TrackParams,
    /// Waited before the build (the test hook [`Worker::setup_delay`]).
    delay: Duration,
    reply: std::sync::mpsc::Sender<Result<Tracker, String>>,
}

/// The thread that builds trackers, one job at a time, until its sender is dropped.
fn spawn_setup_helper() -> std::io::Result<Sender<SetupJob>> {
    let (tx, rx) = std::sync::mpsc::channel::<SetupJob>();
    std::thread::Builder::new()
        .name("dispwatch-setup".into())
        .spawn(move || {
            for job in rx {
                if !job.delay.is_zero() {
                    std::thread::sleep(job.delay);
                }
                // A target too dark or bare to set up now is set aside (lost, tried again
                // by the tracker) rather than keeping every other target from being tracked.
                let built = Tracker::set_up_on(
                    &job.frame,
                    &job.rois,
                    &job.references,
                    &job.params,
                    Untextured::Lost,
                );
                // The worker may have moved on (shutdown): nobody to tell, which is fine.
                let _ = job.reply.send(built.map_err(|e| e.to_string()));
            }
        })?;
    Ok(tx)
}

impl Worker {
    pub(crate) fn run(mut self) {
        // Started before this thread takes its real-time priority, so the (long, CPU-bound)
        // setups run on the default scheduler and never hold up capture.
        let helper = match spawn_setup_helper() {
            Ok(h) => Some(h),
            Err(e) => {
                self.error(format!("cannot start the tracker setup thread: {e}"));
                None
            }
        };
        super::priority::apply(self.realtime_priority, "tracker");
        // Setup (choosing feature points, the alias search) runs on a helper thread while the
        // current tracker, if any, keeps tracking: the loop never stops taking frames for it.
        let mut run = Run {
            tracker: None,
            targets: self
                .setup
                .names
                .iter()
                .map(|_| TargetState::zero())
                .collect(),
            out: Vec::with_capacity(self.setup.names.len()),
            pending: None,
            rebuild: Rebuild::Again,
            backlog: VecDeque::new(),
            backlog_bytes: 0,
            helper,
            set_aside: Vec::new(),
            failed_setups: 0,
            setup_wait: 0,
            last_setup_error: None,
        };
        'turns: loop {
            self.heartbeat.beat();
            while let Ok(cmd) = self.commands.try_recv() {
                match cmd {
                    WorkerCommand::Setup(new) => {
                        run.rebuild = Rebuild::Reload(Box::new(new));
                        // A new setup is tried at once, whatever the old one's failures.
                        run.failed_setups = 0;
                        run.setup_wait = 0;
                    }
                }
            }
            self.poll_setup(&mut run, Duration::ZERO);
            if run.tracker.is_some() && !run.backlog.is_empty() {
                // One held frame a turn, so commands (a reload) and setups are still seen
                // while a long backlog is caught up.
                if let Some((item, dequeued)) = run.backlog.pop_front() {
                    run.backlog_bytes = run.backlog_bytes.saturating_sub(frame_bytes(&item.frame));
                    self.process(item, dequeued, &mut run);
                    if self.stop.is_stopped() {
                        break 'turns;
                    }
                    // The frame size changed inside the backlog: the rest waits for the next
                    // tracker (process holds it again once a setup is pending).
                }
                self.absorb_full_ring(&mut run);
                continue;
            }
            let waiting = run.tracker.is_none() && run.pending.is_some();
            if waiting && run.backlog_bytes >= BACKLOG_BYTES {
                // Full: frames stay in the ring (its policy applies) until the setup is done.
                self.poll_setup(&mut run, IDLE_BEAT);
                if self.stop.is_stopped() {
                    break;
                }
                continue;
            }
            let timeout = if waiting { SETUP_POLL } else { IDLE_BEAT };
            let item = match self.ring.pop(timeout) {
                Popped::Item(f) => f,
                Popped::Timeout => continue,
                Popped::Closed => break,
            };
            self.process(item, Instant::now(), &mut run);
            if self.stop.is_stopped() {
                break;
            }
        }
        // Frames left waiting (in the ring, or held for a setup that did not finish) are not
        // tracked: count them as dropped so the books balance.
        self.ring.drop_held(run.backlog.len() as u64);
        self.ring.drain_as_dropped();
        self.fanout.close();
    }

    /// While a backlog held during a setup is caught up under drop-oldest, a full ring's
    /// frames join the backlog (within its bound): the ring alone holds too few for the
    /// catch-up after a long setup, and its policy would drop frames the tracker has the
    /// throughput for. Under `block` the source just waits, so nothing moves.
    fn absorb_full_ring(&mut self, run: &mut Run) {
        if self.ring.policy() != DropPolicy::DropOldest {
            return;
        }
        while run.backlog_bytes < BACKLOG_BYTES && self.ring.counters().len >= self.ring.capacity()
        {
            match self.ring.pop(Duration::ZERO) {
                Popped::Item(f) => {
                    run.backlog_bytes += frame_bytes(&f.frame);
                    run.backlog.push_back((f, Instant::now()));
                }
                Popped::Timeout | Popped::Closed => break,
            }
        }
    }

    /// Tracks one popped frame, or holds it until the first tracker is ready; starts a setup
    /// when one is due.
    fn process(&mut self, item: RingFrame, dequeued: Instant, run: &mut Run) {
        let waiting = run.pending.is_none() && run.setup_wait > 0;
        if waiting {
            run.setup_wait -= 1;
        }
        if run.tracker.is_none() {
            if waiting {
                // Waiting out failed setups: the frame goes untracked, as it would have
                // with its own failed setup.
                let e = run.last_setup_error.clone();
                self.error(e.unwrap_or_else(|| "no tracker setup yet".to_string()));
                self.ring.done();
                return;
            }
            if run.pending.is_none() {
                self.start_setup(run, &item);
                if let Some(p) = run.pending.as_mut() {
                    p.targets = self.carry_over(&p.setup, &run.targets);
                }
            }
            if run.pending.is_some() {
                run.backlog_bytes += frame_bytes(&item.frame);
                run.backlog.push_back((item, dequeued));
            } else {
                // Not even a setup thread: the frame goes untracked (the error is counted).
                self.ring.done();
            }
            return;
        }
        // A setup due (reload, reselection) starts on this frame, so the frame it is built on
        // is tracked by the current tracker too: the new tracker carries on from there.
        let fresh = run.pending.is_none() && !waiting && !matches!(run.rebuild, Rebuild::No);
        if fresh {
            self.start_setup(run, &item);
        }
        match self.track(&item, dequeued, run) {
            Tracked::Ok => {}
            Tracked::Reselect => {
                if matches!(run.rebuild, Rebuild::No) {
                    run.rebuild = Rebuild::Again;
                }
            }
            Tracked::SizeChanged => {
                // Frames of the new size wait for a tracker chosen on one of them.
                run.tracker = None;
                run.targets
                    .iter_mut()
                    .for_each(|t| *t = TargetState::zero());
                if matches!(run.rebuild, Rebuild::No) {
                    run.rebuild = Rebuild::Again;
                }
            }
        }
        if !self.throttle.is_zero() {
            std::thread::sleep(self.throttle);
        }
        self.ring.done();
        if fresh {
            let targets = self.carry_over_now(run);
            if let Some(p) = run.pending.as_mut() {
                p.targets = targets;
            }
        }
    }

    /// The per-target states a tracker built now on `setup` starts from: a target that keeps
    /// its name and region carries on from its current displacement (its last trustworthy one
    /// when it is lost), any other starts at zero.
    fn carry_over(&self, setup: &TrackSetup, targets: &[TargetState]) -> Vec<TargetState> {
        setup
            .names
            .iter()
            .zip(&setup.rois)
            .map(|(n, r)| {
                let same = self
                    .setup
                    .names
                    .iter()
                    .zip(&self.setup.rois)
                    .position(|(on, or)| on == n && or == r);
                match same.and_then(|i| targets.get(i)) {
                    Some(t) => TargetState {
                        offset: if t.lost_now { t.last_good } else { t.last },
                        ..*t
                    },
                    None => TargetState::zero(),
                }
            })
            .collect()
    }

    /// The carried-over states for the pending setup, from the targets as they are now.
    fn carry_over_now(&self, run: &Run) -> Vec<TargetState> {
        match run.pending.as_ref() {
            Some(p) => self.carry_over(&p.setup, &run.targets),
            None => Vec::new(),
        }
    }

    /// Starts building the due tracker on `item`'s frame, on a helper thread. The per-target
    /// states it starts from are set by the caller once that frame is tracked (or held).
    fn start_setup(&mut self, run: &mut Run, item: &RingFrame) {
        let setup = match std::mem::replace(&mut run.rebuild, Rebuild::No) {
            Rebuild::Reload(new) => *new,
            Rebuild::Again | Rebuild::No => self.setup.clone(),
        };
        let targets = Vec::new();
        let (tx, rx) = std::sync::mpsc::channel();
        let job = SetupJob {
            frame: item.frame.clone(),
            rois: setup.rois.clone(),
            references: setup.references.clone(),
            params: setup.params.clone(),
            delay: self.setup_delay,
            reply: tx,
        };
        let unsent = match run.helper.as_ref() {
            Some(h) => h.send(job).err().map(|e| e.0),
            None => Some(job),
        };
        let sent = match unsent {
            None => Ok(()),
            // The helper is gone (it can only have panicked): a new one, which inherits this
            // thread's scheduling.
            Some(job) => spawn_setup_helper().and_then(|h| {
                let sent = h
                    .send(job)
                    .map_err(|_| std::io::Error::other("the new setup thread ended at once"));
                run.helper = Some(h);
                sent
            }),
        };
        match sent {
            Ok(()) => {
                self.stats.setups.fetch_add(1, Ordering::Relaxed);
                run.pending = Some(Pending {
                    setup,
                    targets,
                    result: rx,
                })
            }
            Err(e) => {
                self.error(format!("cannot start the tracker setup thread: {e}"));
                run.rebuild = if setup == self.setup {
                    Rebuild::Again
                } else {
                    Rebuild::Reload(Box::new(setup))
                };
            }
        }
    }

    /// Adopts a finished setup, waiting for it at most `wait`. A tracker swaps in whole (a
    /// reload's targets take effect from the next frame); a failed setup is tried again on a
    /// later frame, the old tracker tracking meanwhile (a reselection) or nothing (a reload:
    /// the reloaded targets are what the config says now).
    fn poll_setup(&mut self, run: &mut Run, wait: Duration) {
        use std::sync::mpsc::{RecvTimeoutError, TryRecvError};
        let Some(p) = run.pending.as_ref() else {
            return;
        };
        let got = if wait.is_zero() {
            p.result
                .try_recv()
                .map_err(|e| matches!(e, TryRecvError::Disconnected))
        } else {
            p.result
                .recv_timeout(wait)
                .map_err(|e| matches!(e, RecvTimeoutError::Disconnected))
        };
        let built = match got {
            Ok(built) => built,
            Err(false) => return,
            Err(true) => Err("the tracker setup thread ended without a result".to_string()),
        };
        let Some(p) = run.pending.take() else {
            return;
        };
        let reload = p.setup != self.setup;
        // A reselection that would set aside a target the current tracker has set up is
        // worse than the points it has: it fails, and is tried again on a later frame.
        let built = match (built, run.tracker.as_ref()) {
            (Ok(t), Some(old)) if !reload => {
                let worse = t
                    .unset_targets()
                    .find(|&(i, _, _)| old.target(i).is_some())
                    .map(|(i, _, e)| {
                        format!(
                            "target '{}': {e} on this frame (its current points are kept)",
                            p.setup.names.get(i).map_or("?", |n| &**n)
                        )
                    });
                match worse {
                    Some(e) => Err(e),
                    None => Ok(t),
                }
            }
            (built, _) => built,
        };
        if reload {
            self.fanout.set_targets(&p.setup.names);
        }
        match &built {
            Ok(_) => {
                run.failed_setups = 0;
                run.last_setup_error = None;
            }
            Err(e) => {
                run.failed_setups = run.failed_setups.saturating_add(1);
                run.setup_wait = setup_backoff_frames(run.failed_setups);
                run.last_setup_error = Some(e.clone());
            }
        }
        match built {
            Ok(t) => {
                if reload {
                    tracing::info!(targets = p.setup.names.len(), "tracking setup reloaded");
                }
                let note = set_aside_note(&t, &p.setup.names);
                for (i, _, e) in t.unset_targets() {
                    tracing::warn!(
                        target_name = %p.setup.names[i],
                        error = %e,
                        "target set aside: its samples are lost until it can be set up (tried again every {RETRY_SETUP_FRAMES} frames)"
                    );
                }
                run.set_aside = (0..t.len()).map(|i| t.target(i).is_none()).collect();
                run.tracker = Some(t);
                run.targets = self.adopted(&p, &run.targets);
                self.setup = p.setup;
                if let Ok(mut last) = self.stats.last_error.lock() {
                    *last = note;
                }
            }
            Err(e) => {
                if reload {
                    run.tracker = None;
                    run.targets = self.adopted(&p, &run.targets);
                    self.setup = p.setup;
                }
                if matches!(run.rebuild, Rebuild::No) {
                    run.rebuild = Rebuild::Again;
                }
                if run.tracker.is_none() {
                    // Nothing can track the frames held for this setup: each one is a frame
                    // the tracker could not use, as it would have been without the backlog.
                    for _ in run.backlog.drain(..) {
                        self.error(e.clone());
                        self.ring.done();
                    }
                    run.backlog_bytes = 0;
                } else {
                    self.error(e);
                }
            }
        }
    }

    /// The per-target states that go with a finished setup: its displacement offsets, and the
    /// current lost runs of the targets it keeps (a reselection counts lost frames across
    /// tracker swaps).
    fn adopted(&self, p: &Pending, current: &[TargetState]) -> Vec<TargetState> {
        let mut next = p.targets.clone();
        let now = self.carry_over(&p.setup, current);
        for (n, c) in next.iter_mut().zip(now) {
            n.lost_run = c.lost_run;
            n.lost_now = c.lost_now;
        }
        next
    }

    fn error(&self, e: String) {
        self.stats.tracker_errors.fetch_add(1, Ordering::Relaxed);
        let mut last = self
            .stats
            .last_error
            .lock()
            .unwrap_or_else(|p| p.into_inner());
        if last.as_deref() != Some(&e) {
            tracing::warn!(error = %e, "tracker cannot use this frame");
            *last = Some(e);
        }
    }

    fn track(&self, item: &RingFrame, dequeued: Instant, run: &mut Run) -> Tracked {
        let frame = &*item.frame;
        let Some(t) = run.tracker.as_mut() else {
            return Tracked::Ok;
        };
        let out = &mut run.out;
        let targets = &mut run.targets;
        if let Err(e) = t.track_into(frame, out) {
            let changed = matches!(e, crate::track::TrackError::FrameSizeChanged { .. });
            if changed {
                tracing::warn!(error = %e, "frame size changed: choosing feature points again");
            }
            self.error(e.to_string());
            return if changed {
                Tracked::SizeChanged
            } else {
                Tracked::Ok
            };
        }
        if run.set_aside.iter().any(|&a| a) {
            let mut changed = false;
            for (i, aside) in run.set_aside.iter_mut().enumerate() {
                if *aside && t.target(i).is_some() {
                    *aside = false;
                    changed = true;
                    tracing::info!(
                        target_name = %self.setup.names[i],
                        frame = item.frame_index,
                        "target set up: its displacement counts from this frame (plus what it carried over)"
                    );
                }
            }
            if changed {
                if let Ok(mut last) = self.stats.last_error.lock() {
                    *last = set_aside_note(t, &self.setup.names);
                }
            }
        }
        let mut samples = Vec::with_capacity(out.len());
        let mut reselect = false;
        for s in out.iter() {
            let Some(st) = targets.get_mut(s.target) else {
                continue;
            };
            let dx = s.dx_px + st.offset.0;
            let dy = s.dy_px + st.offset.1;
            st.last = (dx, dy);
            if s.status == Status::Lost {
                st.lost_run = st.lost_run.saturating_add(1);
                st.lost_now = true;
                let n = self.setup.reselect_after_lost_frames;
                // (A set-aside target is tried again by the tracker itself.)
                reselect |= n > 0 && st.lost_run >= n && t.target(s.target).is_some();
            } else {
                st.lost_run = 0;
                st.lost_now = false;
                st.last_good = (dx, dy);
            }
            // Converted at the region's centre, as `analyze` does (what lens distortion and a
            // plane need); a point the lens model cannot undistort carries px only.
            let centre = self.setup.rois[s.target].centre();
            let (dx_mm, dy_mm) = match &self.setup.calibration {
                Some(c) => match c.displacement_mm(centre, (dx, dy)) {
                    Ok((x, y)) => (Some(x), Some(y)),
                    Err(_) => (None, None),
                },
                None => (None, None),
            };
            let sigma_mm = self
                .setup
                .calibration
                .as_ref()
                .and_then(|c| sigma_mm(c, centre, s.sigma_px));
            samples.push(Sample {
                frame_index: item.frame_index,
                source_time_s: item.source_time_s,
                wall_time_ms: item.wall_time_ms,
                target: s.target,
                name: self.setup.names[s.target].clone(),
                dx_px: dx,
                dy_px: dy,
                dx_mm,
                dy_mm,
                status: s.status,
                quality: SampleQuality {
                    // With the camera's share at the target and its roll removed.
                    sigma_px: s.sigma_px as f32,
                    sigma_mm,
                    rot_deg: s.rot_deg as f32,
                    doubts: s.doubts,
                    ..s.raw.quality.into()
                },
            });
        }
        self.fanout.publish_frame(super::fanout::LatestFrame {
            frame_index: item.frame_index,
            frame: item.frame.clone(),
        });
        self.fanout.publish(Arc::new(SampleBatch {
            frame_index: item.frame_index,
            source_time_s: item.source_time_s,
            wall_time_ms: item.wall_time_ms,
            event_time_ms: item.event_time_ms,
            arrived: item.arrived,
            dequeued,
            published: Instant::now(),
            samples,
            camera: t.camera().map(CameraSample::from),
            frame_digest: frame_digest(frame, &self.setup.rois, &self.setup.references),
            reference_px: t
                .last_reference()
                .filter(|m| m.status != Status::Lost)
                .map(|m| (m.dx_px, m.dy_px)),
        }));
        if reselect {
            // Choose points again from the next frame on (off this thread; this tracker
            // carries on until then); each target carries on from its last trustworthy
            // displacement (lost ones) or its current one. The runs start again, so a target
            // still lost asks again only after as many lost frames.
            for st in targets.iter_mut() {
                st.lost_run = 0;
            }
            self.stats.reselections.fetch_add(1, Ordering::Relaxed);
            tracing::info!("a target was lost: choosing feature points again");
            return Tracked::Reselect;
        }
        Tracked::Ok
    }
}

/// `sigma_px` (radial, px) in mm at `centre`: the RMS of the lengths the calibration gives
/// a step of `sigma_px` along x and along y there (the scale itself for an isotropic one).
/// `None` for a sigma that is not finite or a point the lens model cannot undistort.
fn sigma_mm(c: &crate::calib::Calibration, centre: (f64, f64), sigma_px: f64) -> Option<f32> {
    if !sigma_px.is_finite() {
        return None;
    }
    let (ax, ay) = c.displacement_mm(centre, (sigma_px, 0.0)).ok()?;
    let (bx, by) = c.displacement_mm(centre, (0.0, sigma_px)).ok()?;
    let v = ((ax * ax + ay * ay + bx * bx + by * by) / 2.0).sqrt();
    v.is_finite().then_some(v as f32)
}

#[cfg(test)]
mod digest_tests {
    use super::*;
    use crate::track::Frame;

    fn roi(x: u32, y: u32) -> Roi {
        Roi {
            x,
            y,
            w: 128,
            h: 128,
        }
    }

    #[test]
    fn frame_digest_tells_identical_frames_from_changed_ones() {
        let (w, h) = (1280, 720);
        let data: Vec<u8> = (0..w * h).map(|i| (i * 7 % 251) as u8).collect();
        let a = Frame::from_u8(w, h, data.clone()).unwrap();
        let rois = [roi(160, 240), roi(480, 240), roi(800, 240)];
        let reference = [roi(1040, 560)];
        let d = frame_digest(&a, &rois, &reference);
        assert_eq!(d, frame_digest(&a.clone(), &rois, &reference));
        // One grey level changed at a sampled pixel (the grid's first point of target 0).
        let mut changed = data;
        changed[(240 + 8) * w + 160 + 8] ^= 1;
        let b = Frame::from_u8(w, h, changed).unwrap();
        assert_ne!(d, frame_digest(&b, &rois, &reference));
    }
}
