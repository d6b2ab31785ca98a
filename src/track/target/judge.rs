//! The verdict on one sample: ok, suspect or lost. One pure function ([`judge`]) holds the
//! rules, in the order the README's "Judge" and "Report" steps give them: a target that was
//! not seen is lost; a seen one is ok only when its points agree, its period is certain, its
//! mean is precise and the template cross-check does not dispute it; otherwise it is suspect.

use super::Doubts;
use crate::track::TrackParams;

/// Fewer than this share of the points agreeing is no measurement at all.
const MIN_SEEN_SHARE: f32 = 0.25;
/// A region that would lie less than this share inside the frame was not seen: whatever
/// matched there is the frame's padding.
const MIN_INSIDE_SHARE: f64 = 0.5;

/// What the escalation ladder's best attempt saw, before the alias check corrects it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Sighting {
    /// Points kept as inliers.
    pub inliers: u32,
    /// Inliers as a share of the target's points.
    pub share: f32,
    /// Median ZNCC of the inliers' windows.
    pub zncc: f32,
    /// Share of the region inside the frame at the result (NaN when the result is not finite).
    pub inside: f64,
}

impl Sighting {
    /// No trustworthy value: no inliers, too few of them, windows that do not correlate, or a
    /// region mostly outside the frame.
    pub(super) fn is_lost(&self, p: &TrackParams) -> bool {
        self.inliers == 0
            || self.share < MIN_SEEN_SHARE
            || self.zncc < p.min_zncc
            || self.inside.is_nan()
            || self.inside < MIN_INSIDE_SHARE
    }

    /// Why a sighting that [`Sighting::is_lost`] is lost: outside the frame, or not seen.
    pub(super) fn lost_doubts(&self, p: &TrackParams) -> Doubts {
        let mut d = Doubts::NONE;
        if self.inside.is_nan() || self.inside < MIN_INSIDE_SHARE {
            d |= Doubts::OUTSIDE;
        }
        if self.inliers == 0 || self.share < MIN_SEEN_SHARE || self.zncc < p.min_zncc {
            d |= Doubts::NOT_SEEN;
        }
        d
    }
}

/// Everything the verdict reads about one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Evidence {
    /// Whether the target was seen at all.
    pub seen: Sighting,
    /// Share of agreeing points of the final result (after an alias correction).
    pub share: f32,
    /// Median window ZNCC of the final result.
    pub zncc: f32,
    /// On a periodic texture, another period matches about as well (or a correction was
    /// needed and did not hold).
    pub period_ambiguous: bool,
    /// Standard error of the mean displacement, px.
    pub std_error_px: f64,
    /// Distance to the ZNCC template cross-check, px; `None` when the check is off or the
    /// prepared region does not cover the result (no verdict).
    pub crosscheck_px: Option<f64>,
}

/// The points agree: enough inliers, and their windows correlate well enough to be ok. Below
/// this the escalation ladder tries its next step.
pub(super) fn agrees(share: f32, zncc: f32, p: &TrackParams) -> bool {
    share >= p.min_inlier_share && zncc >= p.ok_zncc
}

/// Ok, suspect or lost, with every doubt that applies ([`Doubts::status`] is the verdict):
/// lost when not seen; otherwise each of too few agreeing points, windows below the ok
/// correlation, an uncertain period, three standard errors beyond the ok limit and a
/// disputing cross-check makes it suspect.
pub(super) fn judge(e: &Evidence, p: &TrackParams) -> Doubts {
    if e.seen.is_lost(p) {
        return e.seen.lost_doubts(p);
    }
    let mut d = Doubts::NONE;
    // (Each test is "passes", so that a NaN figure doubts, as in `agrees`.)
    let enough_points = e.share >= p.min_inlier_share;
    let correlates = e.zncc >= p.ok_zncc;
    if !enough_points {
        d |= Doubts::FEW_POINTS;
    }
    if !correlates {
        d |= Doubts::LOW_ZNCC;
    }
    if e.period_ambiguous {
        d |= Doubts::PERIOD;
    }
    // An ok sample's error should stay below `ok_error_px`: three standard errors of the
    // mean beyond it are suspect.
    let precise = 3.0 * e.std_error_px <= p.ok_error_px as f64;
    if !precise {
        d |= Doubts::IMPRECISE;
    }
    if e.crosscheck_px.is_some_and(|x| x > p.crosscheck_px as f64) {
        d |= Doubts::CROSSCHECK;
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::Status;

    fn p() -> TrackParams {
        TrackParams::default()
    }

    /// A clean sample: every default threshold passed with room.
    fn clean() -> Evidence {
        let p = p();
        Evidence {
            seen: Sighting {
                inliers: 10,
                share: 1.0,
                zncc: 0.99,
                inside: 1.0,
            },
            share: 1.0,
            zncc: 0.99,
            period_ambiguous: false,
            std_error_px: 0.01,
            crosscheck_px: Some(0.5 * p.crosscheck_px as f64),
        }
    }

    #[test]
    fn a_clean_sample_is_ok_and_without_a_crosscheck_too() {
        assert_eq!(judge(&clean(), &p()), Doubts::NONE);
        let e = Evidence {
            crosscheck_px: None,
            ..clean()
        };
        assert_eq!(judge(&e, &p()).status(), Status::Ok);
    }

    #[test]
    fn not_seen_is_lost_whatever_else_holds() {
        let p = p();
        let seen = clean().seen;
        for s in [
            Sighting { inliers: 0, ..seen },
            Sighting {
                share: MIN_SEEN_SHARE - 0.01,
                ..seen
            },
            Sighting {
                zncc: p.min_zncc - 0.01,
                ..seen
            },
            Sighting {
                inside: MIN_INSIDE_SHARE - 0.01,
                ..seen
            },
            Sighting {
                inside: f64::NAN,
                ..seen
            },
        ] {
            let e = Evidence { seen: s, ..clean() };
            assert_eq!(judge(&e, &p).status(), Status::Lost, "{s:?}");
            assert!(s.is_lost(&p));
        }
        // At the limits it is still seen.
        let s = Sighting {
            share: MIN_SEEN_SHARE,
            zncc: p.min_zncc,
            inside: MIN_INSIDE_SHARE,
            ..seen
        };
        assert!(!s.is_lost(&p));
    }

    #[test]
    fn each_doubt_makes_a_seen_sample_suspect_and_names_itself() {
        let p = p();
        let doubts = [
            (
                Evidence {
                    share: p.min_inlier_share - 0.01,
                    ..clean()
                },
                Doubts::FEW_POINTS,
            ),
            (
                Evidence {
                    zncc: p.ok_zncc - 0.01,
                    ..clean()
                },
                Doubts::LOW_ZNCC,
            ),
            (
                Evidence {
                    period_ambiguous: true,
                    ..clean()
                },
                Doubts::PERIOD,
            ),
            (
                Evidence {
                    std_error_px: p.ok_error_px as f64 / 3.0 + 1e-3,
                    ..clean()
                },
                Doubts::IMPRECISE,
            ),
            (
                Evidence {
                    std_error_px: f64::NAN,
                    ..clean()
                },
                Doubts::IMPRECISE,
            ),
            (
                Evidence {
                    crosscheck_px: Some(p.crosscheck_px as f64 + 0.01),
                    ..clean()
                },
                Doubts::CROSSCHECK,
            ),
        ];
        for (e, want) in doubts {
            let d = judge(&e, &p);
            assert_eq!(d, want, "{e:?}");
            assert_eq!(d.status(), Status::Suspect, "{e:?}");
        }
        // Every doubt that applies is named, not only the first.
        let e = Evidence {
            zncc: p.ok_zncc - 0.01,
            period_ambiguous: true,
            std_error_px: 1.0,
            ..clean()
        };
        let d = judge(&e, &p);
        assert_eq!(d, Doubts::LOW_ZNCC | Doubts::PERIOD | Doubts::IMPRECISE);
        assert_eq!(d.to_string(), "low_zncc+period+imprecise");
    }

    #[test]
    fn a_lost_sample_says_whether_it_was_outside_or_not_seen() {
        let p = p();
        let seen = clean().seen;
        let outside = Sighting {
            inside: MIN_INSIDE_SHARE - 0.01,
            ..seen
        };
        let e = Evidence {
            seen: outside,
            ..clean()
        };
        assert_eq!(judge(&e, &p), Doubts::OUTSIDE);
        let hidden = Sighting { inliers: 0, ..seen };
        let e = Evidence {
            seen: hidden,
            // A lost sample names only why it is lost.
            period_ambiguous: true,
            ..clean()
        };
        assert_eq!(judge(&e, &p), Doubts::NOT_SEEN);
        assert_eq!(judge(&e, &p).status(), Status::Lost);
    }

    #[test]
    fn the_limits_themselves_are_ok() {
        let p = p();
        let e = Evidence {
            share: p.min_inlier_share,
            zncc: p.ok_zncc,
            std_error_px: 0.99 * p.ok_error_px as f64 / 3.0,
            crosscheck_px: Some(p.crosscheck_px as f64),
            ..clean()
        };
        assert_eq!(judge(&e, &p).status(), Status::Ok);
        // A cross-check distance that is not a number disputes nothing (as before the split).
        let e = Evidence {
            crosscheck_px: Some(f64::NAN),
            ..clean()
        };
        assert_eq!(judge(&e, &p).status(), Status::Ok);
    }

    #[test]
    fn the_ok_limit_is_the_users() {
        // 0.05 px standard error: suspect at the default 0.1 px limit, ok at 0.2 px.
        let e = Evidence {
            std_error_px: 0.05,
            ..clean()
        };
        assert_eq!(judge(&e, &p()).status(), Status::Suspect);
        let wide = TrackParams {
            ok_error_px: 0.2,
            ..p()
        };
        assert_eq!(judge(&e, &wide).status(), Status::Ok);
    }
}
