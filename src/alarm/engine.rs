//! The alarm engine: every configured rule with its levels, fed observations with their own
//! times, giving [`Transition`]s. Pure: no clock, no I/O; the caller says what time it is.
//!
//! # Suspect and lost samples
//!
//! Displacement rules (`abs`, `component`, `peak_to_peak`, `rate`) only use samples whose
//! status is `ok`. A `suspect` or `lost` sample neither fires nor resolves anything: the
//! levels keep their state, and a hold in progress starts over (a pending level goes back
//! to normal, a clearing one back to firing), so a firing needs `fire_hold_s` of ok samples
//! beyond the trigger and a resolve `clear_hold_s` of ok samples within the clear
//! threshold. The windows of `peak_to_peak` and `rate` are emptied too, so they never span
//! a gap. A target that stays lost is reported by a `target_lost` rule instead.

use std::collections::VecDeque;

use serde::Serialize;

use super::config::{Component, RuleConfig, RuleKind};
use super::fingerprint::{fingerprint, idempotency_key};
use super::level::{LevelMachine, State};
use super::window::{RangeWindow, SpanWindow};
use super::{Level, Transition};
use crate::track::Status;

/// One target's displacement in one frame, as the rules read it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    pub status: Status,
    pub dx_px: f64,
    pub dy_px: f64,
    /// `None` without `[scale]`.
    pub dx_mm: Option<f64>,
    pub dy_mm: Option<f64>,
}

/// One frame: a reading per target (config order), its digest and the reference's motion.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameReading {
    pub readings: Vec<Reading>,
    /// Cheap digest of the frame (identical frames have identical digests).
    pub frame_digest: u64,
    /// The reference region's own displacement, px; `None` without one or when it is lost.
    pub reference_px: Option<(f64, f64)>,
}

impl From<&crate::pipeline::SampleBatch> for FrameReading {
    fn from(b: &crate::pipeline::SampleBatch) -> Self {
        Self {
            readings: b
                .samples
                .iter()
                .map(|s| Reading {
                    status: s.status,
                    dx_px: s.dx_px,
                    dy_px: s.dy_px,
                    dx_mm: s.dx_mm,
                    dy_mm: s.dy_mm,
                })
                .collect(),
            frame_digest: b.frame_digest,
            reference_px: b.reference_px,
        }
    }
}

/// What the engine is told.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Observation<'a> {
    /// A tracked frame.
    Frame(&'a FrameReading),
    /// The source's state (sent on every change, and may be repeated).
    Source { up: bool },
    /// The pipeline's count of dropped frames since start.
    Drops { dropped_total: u64 },
    /// Time passes (lets duration rules progress when nothing else arrives).
    Tick,
    /// A vibration update (the `frequency_shift` and `vibration_amplitude` rules).
    Modes(&'a super::modal::ModalReading),
}

/// Per-kind state behind a rule's value.
#[derive(Clone, Debug, PartialEq)]
enum Measure {
    Instant,
    Range {
        x: RangeWindow,
        y: RangeWindow,
    },
    Rate(SpanWindow<2>),
    Drops(SpanWindow<1>),
    /// A vibration rule's baseline and band.
    Modal(super::modal::ModalMeasure),
    /// Since when the condition (source down, same digest, target lost) holds.
    Duration {
        since_ms: Option<i64>,
        last_digest: Option<u64>,
    },
}

/// What one observation means for one rule.
enum Eval {
    Value(f64),
    /// Untrustworthy data for this rule: keep states, restart holds.
    Pause,
    /// Nothing for this rule.
    Skip,
}

struct LevelSlot {
    level: Level,
    machine: LevelMachine,
    fingerprint: String,
}

struct Rule {
    id: String,
    kind: RuleKind,
    /// Target index, for rules on a target.
    target: Option<usize>,
    /// Target name, or the subject (`source`, `reference`, `unit`).
    subject: String,
    component: Option<Component>,
    in_px: bool,
    unit: &'static str,
    measure: Measure,
    levels: Vec<LevelSlot>,
    last_value: Option<f64>,
}

/// One level's state, for the API.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LevelStatus {
    pub level: Level,
    pub state: State,
    /// When the current state began, ms since the Unix epoch (`None` when normal).
    pub since_ms: Option<i64>,
    pub trigger: f64,
    pub clear: f64,
    pub fingerprint: String,
}

/// One rule's state, for the API.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RuleStatus {
    pub target: String,
    pub rule: String,
    pub kind: &'static str,
    pub unit: &'static str,
    /// Latest value computed (`None` before the first trustworthy one).
    pub value: Option<f64>,
    pub levels: Vec<LevelStatus>,
}

/// Why the engine cannot be built (the config check prevents all of these).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EngineError {
    #[error("alarm[{index}] ('{rule}'): {message}")]
    Rule {
        index: usize,
        rule: String,
        message: String,
    },
}

/// Every rule of a config.
pub struct Engine {
    rules: Vec<Rule>,
    unit_name: String,
    run: String,
    seq: u64,
    scale: Option<(f64, f64)>,
}

fn kind_unit_is_px(unit: &str) -> bool {
    unit.starts_with("px")
}

impl Engine {
    /// Builds the rules. `targets` are the target names in config order, `scale` the mm/px
    /// factors, `run` a string unique to this process run (part of each idempotency key).
    pub fn new(
        rules: &[RuleConfig],
        targets: &[String],
        scale: Option<(f64, f64)>,
        unit_name: &str,
        run: &str,
    ) -> Result<Self, EngineError> {
        let mut out = Vec::with_capacity(rules.len());
        for (index, r) in rules.iter().enumerate() {
            let err = |message: String| EngineError::Rule {
                index,
                rule: r.id.clone(),
                message,
            };
            let target = match &r.target {
                Some(t) => Some(
                    targets
                        .iter()
                        .position(|n| n == t)
                        .ok_or_else(|| err(format!("no target named '{t}'")))?,
                ),
                None => None,
            };
            let subject = r
                .target
                .clone()
                .unwrap_or_else(|| r.kind.subject().to_string());
            let mut levels = Vec::new();
            let mut unit = "";
            let mut in_px = false;
            for (level, cfg) in [(Level::Warning, &r.warning), (Level::Alarm, &r.alarm)] {
                let Some(cfg) = cfg else { continue };
                let t = cfg
                    .thresholds(r.kind, scale.is_some())
                    .map_err(|p| err(format!("{}.{}: {}", level.name(), p.key, p.message)))?;
                unit = t.unit;
                in_px = t.in_px || kind_unit_is_px(t.unit);
                levels.push(LevelSlot {
                    level,
                    machine: LevelMachine::new(t, r.fire_hold_s, r.clear_hold_s),
                    fingerprint: fingerprint(unit_name, &subject, &r.id, level),
                });
            }
            let window_ms = |default_s: f64| (r.window_s.unwrap_or(default_s) * 1000.0) as i64;
            let measure = match r.kind {
                RuleKind::PeakToPeak => Measure::Range {
                    x: RangeWindow::new(window_ms(1.0)),
                    y: RangeWindow::new(window_ms(1.0)),
                },
                RuleKind::Rate => Measure::Rate(SpanWindow::new(window_ms(1.0))),
                RuleKind::FrameDrop => Measure::Drops(SpanWindow::new(window_ms(10.0))),
                RuleKind::SourceLost | RuleKind::FrozenFrame | RuleKind::TargetLost => {
                    Measure::Duration {
                        since_ms: None,
                        last_digest: None,
                    }
                }
                RuleKind::Abs | RuleKind::Component | RuleKind::ReferenceMotion => Measure::Instant,
                RuleKind::FrequencyShift | RuleKind::VibrationAmplitude => {
                    Measure::Modal(super::modal::ModalMeasure::new(r))
                }
            };
            out.push(Rule {
                id: r.id.clone(),
                kind: r.kind,
                target,
                subject,
                component: r.component,
                in_px,
                unit,
                measure,
                levels,
                last_value: None,
            });
        }
        Ok(Self {
            rules: out,
            unit_name: unit_name.to_string(),
            run: run.to_string(),
            seq: 0,
            scale,
        })
    }

    /// Whether any rule is configured.
    pub fn is_empty(&self) -> bool {
        self.rules.is_empty()
    }

    /// Feeds one observation at `t_ms` (ms since the Unix epoch); transitions go to `out`
    /// in rule order, warning before alarm.
    pub fn observe(&mut self, t_ms: i64, obs: Observation<'_>, out: &mut Vec<Transition>) {
        for i in 0..self.rules.len() {
            let eval = evaluate(&mut self.rules[i], t_ms, obs, self.scale);
            let rule = &mut self.rules[i];
            match eval {
                Eval::Skip => {}
                Eval::Pause => rule.levels.iter_mut().for_each(|l| l.machine.pause(t_ms)),
                Eval::Value(v) => {
                    rule.last_value = Some(v);
                    for slot in rule.levels.iter_mut() {
                        let Some(edge) = slot.machine.observe(t_ms, v) else {
                            continue;
                        };
                        let seq = self.seq;
                        self.seq += 1;
                        out.push(Transition {
                            target: rule.subject.clone(),
                            rule: rule.id.clone(),
                            kind: rule.kind.name().to_string(),
                            level: slot.level,
                            phase: edge.phase,
                            value: edge.value,
                            threshold: edge.threshold,
                            unit: rule.unit.to_string(),
                            since_ms: edge.since_ms,
                            at_ms: edge.at_ms,
                            fingerprint: slot.fingerprint.clone(),
                            idempotency_key: idempotency_key(
                                &slot.fingerprint,
                                edge.at_ms,
                                edge.phase,
                                &self.run,
                                seq,
                            ),
                            unit_name: self.unit_name.clone(),
                        });
                    }
                }
            }
        }
    }

    /// Continues the levels that were firing before a restart (`firing`: their firing
    /// transitions, from [`Outbox::firing`](super::outbox::Outbox::firing)): each level with
    /// the same fingerprint starts as firing, so it makes no second firing and resolves when
    /// its condition is gone. A firing whose level is no longer configured (rule removed,
    /// target renamed) is resolved now, at `now_ms`: returned, for delivery, so no receiver
    /// is left with an incident nobody will close.
    pub fn restore(&mut self, firing: &[Transition], now_ms: i64) -> Vec<Transition> {
        let mut orphans = Vec::new();
        for t in firing {
            let slot = self
                .rules
                .iter_mut()
                .flat_map(|r| r.levels.iter_mut())
                .find(|l| l.fingerprint == t.fingerprint);
            match slot {
                Some(l) => {
                    if !l.machine.state().active() {
                        l.machine.restore_firing(t.at_ms);
                    }
                }
                None => {
                    let seq = self.seq;
                    self.seq += 1;
                    let at_ms = now_ms.max(t.at_ms);
                    orphans.push(Transition {
                        phase: super::Phase::Resolved,
                        since_ms: at_ms,
                        at_ms,
                        idempotency_key: idempotency_key(
                            &t.fingerprint,
                            at_ms,
                            super::Phase::Resolved,
                            &self.run,
                            seq,
                        ),
                        ..t.clone()
                    });
                }
            }
        }
        orphans
    }

    /// Every rule's state now.
    pub fn states(&self) -> Vec<RuleStatus> {
        self.rules
            .iter()
            .map(|r| RuleStatus {
                target: r.subject.clone(),
                rule: r.id.clone(),
                kind: r.kind.name(),
                unit: r.unit,
                value: r.last_value,
                levels: r
                    .levels
                    .iter()
                    .map(|l| LevelStatus {
                        level: l.level,
                        state: l.machine.state(),
                        since_ms: l.machine.since_ms(),
                        trigger: l.machine.trigger(),
                        clear: l.machine.clear(),
                        fingerprint: l.fingerprint.clone(),
                    })
                    .collect(),
            })
            .collect()
    }
}

fn duration_s(since: &mut Option<i64>, bad: bool, t_ms: i64) -> f64 {
    if bad {
        let s = *since.get_or_insert(t_ms);
        (t_ms - s).max(0) as f64 / 1000.0
    } else {
        *since = None;
        0.0
    }
}

fn evaluate(r: &mut Rule, t_ms: i64, obs: Observation<'_>, scale: Option<(f64, f64)>) -> Eval {
    match (r.kind, obs) {
        (k, Observation::Frame(f)) if k.is_displacement() => {
            let Some(s) = r.target.and_then(|i| f.readings.get(i)) else {
                return Eval::Skip;
            };
            let xy = if r.in_px {
                Some((s.dx_px, s.dy_px))
            } else {
                s.dx_mm.zip(s.dy_mm)
            };
            let (Some((x, y)), Status::Ok) = (xy, s.status) else {
                match &mut r.measure {
                    Measure::Range { x, y } => {
                        x.clear();
                        y.clear();
                    }
                    Measure::Rate(w) => w.clear(),
                    _ => {}
                }
                return Eval::Pause;
            };
            let pick = |c: Option<Component>| match c {
                Some(Component::Dx) => x,
                _ => y,
            };
            match (&mut r.measure, k) {
                (_, RuleKind::Abs) => Eval::Value(x.hypot(y)),
                (_, RuleKind::Component) => Eval::Value(pick(r.component)),
                (Measure::Range { x: wx, y: wy }, _) => {
                    let (rx, ry) = (wx.push(t_ms, x), wy.push(t_ms, y));
                    Eval::Value(match r.component {
                        Some(Component::Dx) => rx,
                        Some(Component::Dy) => ry,
                        None => rx.max(ry),
                    })
                }
                (Measure::Rate(w), _) => match w.push(t_ms, [x, y]) {
                    Some(([x0, y0], span_s)) => Eval::Value((x - x0).hypot(y - y0) / span_s),
                    None => Eval::Skip,
                },
                _ => Eval::Skip,
            }
        }
        (RuleKind::TargetLost, Observation::Frame(f)) => {
            let Some(s) = r.target.and_then(|i| f.readings.get(i)) else {
                return Eval::Skip;
            };
            match &mut r.measure {
                Measure::Duration { since_ms, .. } => {
                    Eval::Value(duration_s(since_ms, s.status == Status::Lost, t_ms))
                }
                _ => Eval::Skip,
            }
        }
        (RuleKind::FrozenFrame, Observation::Frame(f)) => match &mut r.measure {
            Measure::Duration {
                since_ms,
                last_digest,
            } => {
                let same = *last_digest == Some(f.frame_digest);
                *last_digest = Some(f.frame_digest);
                if !same {
                    *since_ms = None;
                }
                // The first identical frame starts the clock at the previous frame's time
                // would be more exact; starting it at the first repeat is conservative.
                Eval::Value(duration_s(since_ms, same, t_ms))
            }
            _ => Eval::Skip,
        },
        (RuleKind::ReferenceMotion, Observation::Frame(f)) => match f.reference_px {
            Some((x, y)) if r.in_px => Eval::Value(x.hypot(y)),
            Some((x, y)) => match scale {
                Some((sx, sy)) => Eval::Value((x * sx).hypot(y * sy)),
                None => Eval::Pause,
            },
            None => Eval::Pause,
        },
        (k, Observation::Modes(m)) => match &mut r.measure {
            Measure::Modal(mm) => match mm.evaluate(k, r.target, m, r.in_px) {
                super::modal::ModalEval::Value(v) => Eval::Value(v),
                super::modal::ModalEval::Pause => Eval::Pause,
                super::modal::ModalEval::Skip => Eval::Skip,
            },
            _ => Eval::Skip,
        },
        (RuleKind::SourceLost, Observation::Source { up }) => match &mut r.measure {
            Measure::Duration { since_ms, .. } => Eval::Value(duration_s(since_ms, !up, t_ms)),
            _ => Eval::Skip,
        },
        (RuleKind::SourceLost, Observation::Tick) => match &mut r.measure {
            Measure::Duration { since_ms, .. } => {
                let bad = since_ms.is_some();
                Eval::Value(duration_s(since_ms, bad, t_ms))
            }
            _ => Eval::Skip,
        },
        (RuleKind::FrameDrop, Observation::Drops { dropped_total }) => match &mut r.measure {
            Measure::Drops(w) => match w.push(t_ms, [dropped_total as f64]) {
                Some(([d0], span_s)) => Eval::Value((dropped_total as f64 - d0).max(0.0) / span_s),
                None => Eval::Skip,
            },
            _ => Eval::Skip,
        },
        _ => Eval::Skip,
    }
}

/// The most recent transitions, oldest first, at most `capacity` (for the API).
#[derive(Clone, Debug, Default)]
pub struct Recent {
    capacity: usize,
    items: VecDeque<Transition>,
}

impl Recent {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity,
            items: VecDeque::with_capacity(capacity.min(1024)),
        }
    }

    pub fn push(&mut self, t: Transition) {
        if self.items.len() == self.capacity {
            self.items.pop_front();
        }
        if self.capacity > 0 {
            self.items.push_back(t);
        }
    }

    pub fn iter(&self) -> impl DoubleEndedIterator<Item = &Transition> {
        self.items.iter()
    }
}

#[cfg(test)]
#[path = "engine_tests.rs"]
mod tests;
