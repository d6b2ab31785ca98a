//! What a target reports per frame: a displacement, how far it can be trusted ([`Status`]), and
//! the figures behind that ([`Quality`]). Shared by the tracker, the pipeline, the store and the
//! API.

/// How far a sample can be trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Status {
    /// Consistent, well-conditioned, confirmed.
    Ok,
    /// A value is given but something disagrees (few inliers, low correlation, cross-check).
    Suspect,
    /// No trustworthy value: the target is occluded, out of view or not found. The displacement
    /// fields then hold the prediction, and the target is searched for in the next frame.
    Lost,
}

impl Status {
    /// The less trustworthy of two statuses.
    pub fn worst(self, other: Status) -> Status {
        self.max(other)
    }
    /// `ok`, `suspect` or `lost`.
    pub fn name(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Suspect => "suspect",
            Status::Lost => "lost",
        }
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Status {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ok" => Ok(Status::Ok),
            "suspect" => Ok(Status::Suspect),
            "lost" => Ok(Status::Lost),
            _ => Err(format!("'{s}' is not a status (ok, suspect, lost)")),
        }
    }
}

/// Why a sample is not ok: every doubt that applied, as a set. Empty exactly when the sample
/// is ok; any of the lost causes makes it lost ([`Doubts::status`]). The API and the stream
/// list the names (`["period", "imprecise"]`), the CSV joins them with `+`, the store keeps
/// the bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Doubts(u16);

impl Doubts {
    /// None: an ok sample.
    pub const NONE: Doubts = Doubts(0);
    /// Lost: too few points found, or their windows do not correlate at all (occluded, out
    /// of focus, changed beyond recognition).
    pub const NOT_SEEN: Doubts = Doubts(1);
    /// Lost: the region would lie mostly outside the frame.
    pub const OUTSIDE: Doubts = Doubts(1 << 1);
    /// Lost: the target was set aside (its region has too little texture to track).
    pub const SET_ASIDE: Doubts = Doubts(1 << 2);
    /// Lost: the camera's motion could not be measured (every reference region lost), so
    /// the target's cannot be told from it.
    pub const CAMERA_LOST: Doubts = Doubts(1 << 3);
    /// Suspect: too few of the target's points agree on one motion (part of it hidden, or
    /// deformed).
    pub const FEW_POINTS: Doubts = Doubts(1 << 4);
    /// Suspect: the windows correlate with their reference below the ok level (lighting,
    /// blur, something in front).
    pub const LOW_ZNCC: Doubts = Doubts(1 << 5);
    /// Suspect: a periodic texture whose period is not certain (another period matches
    /// about as well, or the target was found again on another period than its motion
    /// said).
    pub const PERIOD: Doubts = Doubts(1 << 6);
    /// Suspect: three standard errors (`sigma_px`) exceed the ok limit (noise, low light,
    /// an inter-frame codec's motion vectors, an uncertain camera motion at the target).
    pub const IMPRECISE: Doubts = Doubts(1 << 7);
    /// Suspect: the template cross-check puts the target elsewhere.
    pub const CROSSCHECK: Doubts = Doubts(1 << 8);
    /// Suspect: the camera's motion is in doubt (its fits disagree, few reference points
    /// agree, or a reference region is itself suspect).
    pub const CAMERA: Doubts = Doubts(1 << 9);

    /// Every doubt with its name, in the order they are listed.
    pub const ALL: [(Doubts, &'static str); 10] = [
        (Doubts::NOT_SEEN, "not_seen"),
        (Doubts::OUTSIDE, "outside"),
        (Doubts::SET_ASIDE, "set_aside"),
        (Doubts::CAMERA_LOST, "camera_lost"),
        (Doubts::FEW_POINTS, "few_points"),
        (Doubts::LOW_ZNCC, "low_zncc"),
        (Doubts::PERIOD, "period"),
        (Doubts::IMPRECISE, "imprecise"),
        (Doubts::CROSSCHECK, "crosscheck"),
        (Doubts::CAMERA, "camera"),
    ];
    /// The doubts that make a sample lost rather than suspect.
    const LOST: u16 =
        Doubts::NOT_SEEN.0 | Doubts::OUTSIDE.0 | Doubts::SET_ASIDE.0 | Doubts::CAMERA_LOST.0;

    /// The set as stored (one bit per doubt).
    pub fn bits(self) -> u16 {
        self.0
    }
    /// The set of stored `bits`; bits no doubt has are dropped.
    pub fn from_bits(bits: u16) -> Doubts {
        let known = Doubts::ALL.iter().fold(0, |a, (d, _)| a | d.0);
        Doubts(bits & known)
    }
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// Whether every doubt of `other` is in this set.
    pub fn contains(self, other: Doubts) -> bool {
        self.0 & other.0 == other.0
    }
    /// The names of the doubts in the set, in [`Doubts::ALL`]'s order.
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        Doubts::ALL
            .into_iter()
            .filter(move |(d, _)| self.contains(*d))
            .map(|(_, n)| n)
    }
    /// Ok without doubts, lost with any lost cause, suspect otherwise.
    pub fn status(self) -> Status {
        if self.0 & Doubts::LOST != 0 {
            Status::Lost
        } else if self.0 != 0 {
            Status::Suspect
        } else {
            Status::Ok
        }
    }
}

impl std::ops::BitOr for Doubts {
    type Output = Doubts;
    fn bitor(self, o: Doubts) -> Doubts {
        Doubts(self.0 | o.0)
    }
}

impl std::ops::BitOrAssign for Doubts {
    fn bitor_assign(&mut self, o: Doubts) {
        self.0 |= o.0;
    }
}

/// The names joined by `+` (`period+imprecise`); empty for none.
impl std::fmt::Display for Doubts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, n) in self.names().enumerate() {
            if i > 0 {
                f.write_str("+")?;
            }
            f.write_str(n)?;
        }
        Ok(())
    }
}

impl std::str::FromStr for Doubts {
    type Err = String;
    /// The CSV form: names joined by `+`, empty for none.
    fn from_str(s: &str) -> Result<Self, String> {
        let mut d = Doubts::NONE;
        for n in s.split('+').filter(|n| !n.is_empty()) {
            match Doubts::ALL.iter().find(|(_, name)| *name == n) {
                Some((x, _)) => d |= *x,
                None => {
                    let names: Vec<&str> = Doubts::ALL.iter().map(|(_, n)| *n).collect();
                    return Err(format!("'{n}' is not a doubt ({})", names.join(", ")));
                }
            }
        }
        Ok(d)
    }
}

/// A list of names (`[]` for an ok sample).
impl serde::Serialize for Doubts {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeSeq;
        let mut seq = s.serialize_seq(None)?;
        for n in self.names() {
            seq.serialize_element(n)?;
        }
        seq.end()
    }
}

/// Quality figures of one sample.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Quality {
    /// Points kept as inliers.
    pub inliers: u32,
    /// Points the target has.
    pub points: u32,
    /// Median ZNCC between the inliers' reference windows and their windows in this frame.
    pub zncc: f32,
    /// Median RMS residual after photometric normalisation, grey levels.
    pub residual: f32,
    /// Smallest eigenvalue of the LK normal matrix per pixel, median over points (grey²/px²).
    pub min_eig: f32,
    /// Median forward-backward error of the windows that were checked, px: only questionable
    /// windows are (residual above the others', correlation below `ok_zncc`), so 0 means none
    /// needed it. NaN when the check is off.
    pub fb_error_px: f32,
    /// Distance between the LK result and the ZNCC template cross-check, px (NaN when off).
    pub crosscheck_px: f32,
    /// Robust spread of the inliers around the consensus, px.
    pub spread_px: f32,
    /// Pyramid levels used above full resolution.
    pub levels: u32,
    /// True when this frame needed a template search to find the target.
    pub reacquired: bool,
    /// Standard error of the displacement (radial, 1 sigma), px: for the LK methods the
    /// largest of the windows' scatter, the LK covariance figure and the white-noise model
    /// (with the camera's, the codec's and, for the one-solve methods, the unconverged
    /// step's terms; docs/tracker.md); for the template methods the match's setup-measured
    /// bias, noise and model-error terms. Ok needs three of it within `ok_error_px`.
    /// Infinite for a lost sample; 0 where nothing was measured (frame 0, a stored row).
    pub sigma_px: f32,
    /// Rotation of the points about the region's centre in the image, degrees (0 with the
    /// translation model); the camera's roll is still in it.
    pub rot_deg: f32,
    /// Why the target's own measurement is not ok (before the camera's doubts and its
    /// share of the sigma): empty when it is.
    pub doubts: Doubts,
}

/// One frame's measurement of one target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Displacement from frame 0, px (+x right).
    pub dx_px: f64,
    /// Displacement from frame 0, px (+y down).
    pub dy_px: f64,
    pub status: Status,
    pub quality: Quality,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn doubts_read_back_from_their_names_and_bits_and_give_the_status() {
        assert_eq!(Doubts::NONE.status(), Status::Ok);
        assert_eq!(Doubts::NONE.to_string(), "");
        assert_eq!("".parse::<Doubts>(), Ok(Doubts::NONE));
        let mut all = Doubts::NONE;
        for (d, name) in Doubts::ALL {
            assert_eq!(d.to_string(), name);
            assert_eq!(name.parse::<Doubts>(), Ok(d));
            assert_eq!(Doubts::from_bits(d.bits()), d);
            let lost = matches!(
                d,
                Doubts::NOT_SEEN | Doubts::OUTSIDE | Doubts::SET_ASIDE | Doubts::CAMERA_LOST
            );
            let want = if lost { Status::Lost } else { Status::Suspect };
            assert_eq!(d.status(), want, "{name}");
            // A lost cause outweighs any other doubt.
            assert_eq!((d | Doubts::PERIOD).status(), want, "{name}");
            assert_eq!(all.bits() & d.bits(), 0, "{name} shares a bit");
            all |= d;
        }
        let s = all.to_string();
        assert_eq!(s.parse::<Doubts>(), Ok(all), "{s}");
        // Bits no doubt has (a newer file's) are dropped, not misread.
        assert_eq!(Doubts::from_bits(u16::MAX), all);
        let e = "period+glare".parse::<Doubts>().unwrap_err();
        assert!(e.contains("'glare'") && e.contains("imprecise"), "{e}");
    }
}
