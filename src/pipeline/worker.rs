//! The tracker worker thread: pops frames from the ring, drives one [`Tracker`] (which keeps
//! its pyramids and buffers across frames), turns each frame into one sample per target and
//! publishes the batch. It beats a heartbeat on every loop turn, frames or not, so the
//! systemd watchdog sees the loop alive while a camera is lost.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::capture::RingFrame;
use super::fanout::Fanout;
use super::ring::{Popped, Ring};
use super::sample::{Sample, SampleBatch};
use super::settings::Settings;
use super::stop::StopSignal;
use crate::track::{Roi, Status, TrackParams, Tracker, TrackerSample};

/// How long the worker waits for a frame before beating anyway.
pub(crate) const IDLE_BEAT: Duration = Duration::from_millis(200);

/// What the worker tracks: the part of the config a reload may change without touching the
/// source.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct TrackSetup {
    pub names: Vec<Arc<str>>,
    pub rois: Vec<Roi>,
    pub reference: Option<Roi>,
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
            reference: cfg.reference(),
            params: cfg.track_params(),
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
    pub last_error: Mutex<Option<String>>,
}

/// Pixels sampled per region by [`frame_digest`] (a grid of side `DIGEST_GRID`).
const DIGEST_GRID: usize = 8;

/// FNV-1a over an 8x8 grid of pixels in each target and reference region: 64 reads per
/// region (well under a microsecond for a few targets), enough to tell a frozen source
/// (the same buffer again) from a live one, whose sensor noise changes the grey levels.
pub fn frame_digest(frame: &crate::track::Frame, rois: &[Roi], reference: Option<Roi>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let (w, hgt) = (frame.width(), frame.height());
    for r in rois.iter().chain(reference.iter()) {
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
    /// `SCHED_FIFO` priority of the thread (0 = default scheduler).
    pub realtime_priority: u8,
}

/// Per-target continuity across tracker rebuilds (reload, reselection).
struct TargetState {
    /// Added to the tracker's displacement (the displacement at the last rebuild), px.
    offset: (f64, f64),
    /// Latest published displacement, px.
    last: (f64, f64),
    /// Latest displacement with status ok or suspect, px.
    last_good: (f64, f64),
    lost_run: u32,
}

impl TargetState {
    fn zero() -> Self {
        Self {
            offset: (0.0, 0.0),
            last: (0.0, 0.0),
            last_good: (0.0, 0.0),
            lost_run: 0,
        }
    }
}

impl Worker {
    pub(crate) fn run(mut self) {
        super::priority::apply(self.realtime_priority, "tracker");
        let mut tracker: Option<Tracker> = None;
        let mut targets: Vec<TargetState> = self
            .setup
            .names
            .iter()
            .map(|_| TargetState::zero())
            .collect();
        let mut out: Vec<TrackerSample> = Vec::with_capacity(self.setup.names.len());
        loop {
            self.heartbeat.beat();
            while let Ok(cmd) = self.commands.try_recv() {
                match cmd {
                    WorkerCommand::Setup(new) => {
                        targets = new
                            .names
                            .iter()
                            .zip(&new.rois)
                            .map(|(n, r)| {
                                let same = self
                                    .setup
                                    .names
                                    .iter()
                                    .zip(&self.setup.rois)
                                    .position(|(on, or)| on == n && or == r);
                                match same {
                                    Some(i) => TargetState {
                                        offset: targets[i].last,
                                        lost_run: 0,
                                        ..targets[i]
                                    },
                                    None => TargetState::zero(),
                                }
                            })
                            .collect();
                        self.fanout.set_targets(&new.names);
                        self.setup = new;
                        tracker = None;
                        tracing::info!(targets = self.setup.names.len(), "tracking setup reloaded");
                    }
                }
            }
            let item = match self.ring.pop(IDLE_BEAT) {
                Popped::Item(f) => f,
                Popped::Timeout => continue,
                Popped::Closed => break,
            };
            let dequeued = Instant::now();
            self.track(&item, dequeued, &mut tracker, &mut targets, &mut out);
            if !self.throttle.is_zero() {
                std::thread::sleep(self.throttle);
            }
            self.ring.done();
            if self.stop.is_stopped() {
                break;
            }
        }
        // Frames left waiting are not tracked: count them as dropped so the books balance.
        self.ring.drain_as_dropped();
        self.fanout.close();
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

    fn track(
        &self,
        item: &RingFrame,
        dequeued: Instant,
        tracker: &mut Option<Tracker>,
        targets: &mut [TargetState],
        out: &mut Vec<TrackerSample>,
    ) {
        let frame = &*item.frame;
        if tracker.is_none() {
            match Tracker::new(
                frame,
                &self.setup.rois,
                self.setup.reference,
                &self.setup.params,
            ) {
                Ok(t) => *tracker = Some(t),
                Err(e) => return self.error(e.to_string()),
            }
            if let Ok(mut last) = self.stats.last_error.lock() {
                *last = None;
            }
        }
        let Some(t) = tracker.as_mut() else { return };
        if let Err(e) = t.track_into(frame, out) {
            if matches!(e, crate::track::TrackError::FrameSizeChanged { .. }) {
                tracing::warn!(error = %e, "frame size changed: choosing feature points again");
                *tracker = None;
                targets.iter_mut().for_each(|t| *t = TargetState::zero());
            }
            return self.error(e.to_string());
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
                let n = self.setup.reselect_after_lost_frames;
                reselect |= n > 0 && st.lost_run >= n;
            } else {
                st.lost_run = 0;
                st.last_good = (dx, dy);
            }
            // Converted at the region's centre, as `analyze` does (what lens distortion and a
            // plane need); a point the lens model cannot undistort carries px only.
            let (dx_mm, dy_mm) = match &self.setup.calibration {
                Some(c) => match c.displacement_mm(self.setup.rois[s.target].centre(), (dx, dy)) {
                    Ok((x, y)) => (Some(x), Some(y)),
                    Err(_) => (None, None),
                },
                None => (None, None),
            };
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
                quality: s.raw.quality.into(),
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
            arrived: item.arrived,
            dequeued,
            published: Instant::now(),
            samples,
            frame_digest: frame_digest(frame, &self.setup.rois, self.setup.reference),
            reference_px: t
                .last_reference()
                .filter(|m| m.status != Status::Lost)
                .map(|m| (m.dx_px, m.dy_px)),
        }));
        if reselect {
            // Choose points again on the next frame; each target carries on from its last
            // trustworthy displacement (lost ones) or its current one.
            for st in targets.iter_mut() {
                st.offset = if st.lost_run > 0 {
                    st.last_good
                } else {
                    st.last
                };
                st.lost_run = 0;
            }
            *tracker = None;
            self.stats.reselections.fetch_add(1, Ordering::Relaxed);
            tracing::info!("a target was lost: choosing feature points again");
        }
    }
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
        let reference = Some(roi(1040, 560));
        let d = frame_digest(&a, &rois, reference);
        assert_eq!(d, frame_digest(&a.clone(), &rois, reference));
        // One grey level changed at a sampled pixel (the grid's first point of target 0).
        let mut changed = data;
        changed[(240 + 8) * w + 160 + 8] ^= 1;
        let b = Frame::from_u8(w, h, changed).unwrap();
        assert_ne!(d, frame_digest(&b, &rois, reference));
    }
}
