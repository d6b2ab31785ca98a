//! `[source.controls]` for a V4L2 camera, as pure code behind the [`ControlDevice`] seam: the
//! names `v4l2-ctl --list-ctrls` prints -> control ids, menu items by number or by name, the
//! order they are set in (an automatic mode off before its manual value), the read-back report
//! (requested vs actual) and the warnings for automatic focus and exposure left on. The device
//! side (the `v4l` crate) is in `device.rs`; everything here is tested with a fake camera.
//!
//! Why it matters: autofocus that hunts changes the image scale (focus breathing) and
//! auto-exposure changes the brightness frame to frame; a measuring camera runs with both fixed.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::capture::settings::ControlSetting;
use crate::section::Problem;

/// What kind of value a control takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControlKind {
    Integer,
    Boolean,
    /// Items with names; set by index or by name.
    Menu,
    /// Items that are numbers; set by index.
    IntegerMenu,
    /// Anything else (buttons, strings, compound): listed, not settable from the config.
    Other,
}

/// One control as the camera describes it (`VIDIOC_QUERY_EXT_CTRL`).
#[derive(Clone, Debug, PartialEq)]
pub struct ControlInfo {
    pub id: u32,
    /// The driver's name, e.g. `Focus, Automatic Continuous`.
    pub label: String,
    pub kind: ControlKind,
    pub minimum: i64,
    pub maximum: i64,
    pub step: u64,
    pub default: i64,
    /// Menu items `(index, name)`; empty for other kinds.
    pub menu: Vec<(i64, String)>,
    /// Inactive right now (typically a manual value while its automatic mode is on).
    pub inactive: bool,
    /// Read-only or disabled: cannot be set.
    pub read_only: bool,
}

impl ControlInfo {
    /// The name `v4l2-ctl --list-ctrls` prints and `[source.controls]` takes.
    pub fn name(&self) -> String {
        config_name(&self.label)
    }

    /// The menu item name of `value`, for menus.
    pub fn item_name(&self, value: i64) -> Option<&str> {
        self.menu
            .iter()
            .find(|(i, _)| *i == value)
            .map(|(_, n)| n.as_str())
    }

    /// `value` as the config would write it: `true`/`false`, a number, or a menu item with its
    /// name in a comment.
    pub fn config_value(&self, value: i64) -> String {
        match self.kind {
            ControlKind::Boolean => (value != 0).to_string(),
            _ => value.to_string(),
        }
    }
}

/// The camera, as far as controls go. `device.rs` implements it on a `v4l::Device`.
pub trait ControlDevice {
    /// Every control the camera has.
    fn controls(&mut self) -> std::io::Result<Vec<ControlInfo>>;
    /// The current value of one.
    fn get(&mut self, id: u32) -> std::io::Result<i64>;
    /// Sets one.
    fn set(&mut self, info: &ControlInfo, value: i64) -> std::io::Result<()>;
}

/// The kernel's name -> `v4l2-ctl`'s: lower case, every run of other characters one `_`, none
/// at the ends (`Focus, Automatic Continuous` -> `focus_automatic_continuous`).
pub fn config_name(label: &str) -> String {
    let mut out = String::with_capacity(label.len());
    for c in label.chars() {
        if c.is_ascii_alphanumeric() {
            out.push(c.to_ascii_lowercase());
        } else if !out.is_empty() && !out.ends_with('_') {
            out.push('_');
        }
    }
    while out.ends_with('_') {
        out.pop();
    }
    out
}

/// Standard controls that are known without a device: the id, today's name, older names
/// (kernels before 5.x, still in many guides), the kind, and for menus their standard items.
struct Known {
    id: u32,
    name: &'static str,
    aliases: &'static [&'static str],
    kind: ControlKind,
    /// Menu items, or for booleans nothing.
    items: &'static [(i64, &'static str)],
    /// The manual controls this automatic mode blocks while on (empty: not an automatic mode).
    governs: &'static [u32],
    /// The value that turns this automatic mode off.
    off: i64,
}

const BASE: u32 = 0x0098_0900;
const CAMERA: u32 = 0x009a_0900;
const CID_AUTO_WHITE_BALANCE: u32 = BASE + 12;
const CID_WHITE_BALANCE_TEMPERATURE: u32 = BASE + 26;
const CID_AUTOGAIN: u32 = BASE + 18;
const CID_GAIN: u32 = BASE + 19;
const CID_EXPOSURE_AUTO: u32 = CAMERA + 1;
const CID_EXPOSURE_ABSOLUTE: u32 = CAMERA + 2;
const CID_EXPOSURE_AUTO_PRIORITY: u32 = CAMERA + 3;
const CID_FOCUS_ABSOLUTE: u32 = CAMERA + 10;
const CID_FOCUS_AUTO: u32 = CAMERA + 12;

const KNOWN: &[Known] = &[
    Known {
        id: CID_FOCUS_AUTO,
        name: "focus_automatic_continuous",
        aliases: &["focus_auto"],
        kind: ControlKind::Boolean,
        items: &[],
        governs: &[CID_FOCUS_ABSOLUTE],
        off: 0,
    },
    Known {
        id: CID_FOCUS_ABSOLUTE,
        name: "focus_absolute",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: CID_EXPOSURE_AUTO,
        name: "auto_exposure",
        aliases: &["exposure_auto"],
        kind: ControlKind::Menu,
        items: &[
            (0, "Auto Mode"),
            (1, "Manual Mode"),
            (2, "Shutter Priority Mode"),
            (3, "Aperture Priority Mode"),
        ],
        governs: &[CID_EXPOSURE_ABSOLUTE],
        off: 1,
    },
    Known {
        id: CID_EXPOSURE_ABSOLUTE,
        name: "exposure_time_absolute",
        aliases: &["exposure_absolute"],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: CID_EXPOSURE_AUTO_PRIORITY,
        name: "exposure_dynamic_framerate",
        aliases: &["exposure_auto_priority"],
        kind: ControlKind::Boolean,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: CID_AUTO_WHITE_BALANCE,
        name: "white_balance_automatic",
        aliases: &["white_balance_temperature_auto"],
        kind: ControlKind::Boolean,
        items: &[],
        governs: &[CID_WHITE_BALANCE_TEMPERATURE],
        off: 0,
    },
    Known {
        id: CID_WHITE_BALANCE_TEMPERATURE,
        name: "white_balance_temperature",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: CID_AUTOGAIN,
        name: "gain_automatic",
        aliases: &["autogain"],
        kind: ControlKind::Boolean,
        items: &[],
        governs: &[CID_GAIN],
        off: 0,
    },
    Known {
        id: CID_GAIN,
        name: "gain",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: BASE + 24,
        name: "power_line_frequency",
        aliases: &[],
        kind: ControlKind::Menu,
        items: &[(0, "Disabled"), (1, "50 Hz"), (2, "60 Hz"), (3, "Auto")],
        governs: &[],
        off: 0,
    },
    Known {
        id: BASE,
        name: "brightness",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: BASE + 1,
        name: "contrast",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: BASE + 27,
        name: "sharpness",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: BASE + 28,
        name: "backlight_compensation",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
    Known {
        id: CAMERA + 13,
        name: "zoom_absolute",
        aliases: &[],
        kind: ControlKind::Integer,
        items: &[],
        governs: &[],
        off: 0,
    },
];

fn known_by_name(name: &str) -> Option<&'static Known> {
    KNOWN
        .iter()
        .find(|k| k.name == name || k.aliases.contains(&name))
}

fn known_by_id(id: u32) -> Option<&'static Known> {
    KNOWN.iter().find(|k| k.id == id)
}

/// What can go wrong setting controls: each makes the source down with this message (a
/// value the camera refuses is not here: that is a warning in the report).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("source.controls.{name}: the camera has no such control; it offers: {offered}")]
    Unknown { name: String, offered: String },
    #[error("source.controls.{name}: {reason}")]
    BadValue { name: String, reason: String },
    #[error("listing the camera's controls failed: {reason}")]
    Device { reason: String },
}

/// The camera control a config name means: its own name, or a known older name of the same id.
fn find<'a>(name: &str, offered: &'a [ControlInfo]) -> Option<&'a ControlInfo> {
    offered.iter().find(|c| c.name() == name).or_else(|| {
        let k = known_by_name(name)?;
        offered.iter().find(|c| c.id == k.id)
    })
}

/// The integer a config value means for `info`, or why it does not fit its kind.
fn resolve(info: &ControlInfo, value: &ControlSetting) -> Result<i64, String> {
    let items = || {
        info.menu
            .iter()
            .map(|(i, n)| format!("{i} \"{n}\""))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match (info.kind, value) {
        (ControlKind::Boolean, ControlSetting::Bool(b)) => Ok(i64::from(*b)),
        (ControlKind::Boolean, ControlSetting::Int(i @ (0 | 1))) => Ok(*i),
        (ControlKind::Boolean, v) => Err(format!("{v} is not a boolean, expected true or false")),
        (ControlKind::Integer, ControlSetting::Int(i)) => Ok(*i),
        (ControlKind::Integer, v) => Err(format!(
            "{v} is not an integer, expected {} to {}",
            info.minimum, info.maximum
        )),
        (ControlKind::Menu | ControlKind::IntegerMenu, ControlSetting::Int(i)) => {
            if info.menu.iter().any(|(k, _)| k == i) {
                Ok(*i)
            } else {
                Err(format!("{i} is not one of the items: {}", items()))
            }
        }
        (ControlKind::Menu | ControlKind::IntegerMenu, ControlSetting::Name(n)) => info
            .menu
            .iter()
            .find(|(_, item)| item.eq_ignore_ascii_case(n.trim()))
            .map(|(i, _)| *i)
            .ok_or_else(|| format!("\"{n}\" is not one of the items: {}", items())),
        (ControlKind::Menu | ControlKind::IntegerMenu, v) => Err(format!(
            "{v} is not a menu item, expected its number or name: {}",
            items()
        )),
        (ControlKind::Other, _) => Err(format!(
            "'{}' is not an integer, boolean or menu control and cannot be set here",
            info.label
        )),
    }
}

/// One control to set, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The name as the config wrote it.
    pub name: String,
    pub info: ControlInfo,
    /// The config's value as written (`false`, `"Manual Mode"`, `250`).
    pub requested: String,
    pub value: i64,
}

/// True for automatic modes: set first, so their manual values are writable when set.
fn is_automatic(info: &ControlInfo) -> bool {
    known_by_id(info.id).is_some_and(|k| !k.governs.is_empty()) || info.name().contains("auto")
}

/// Resolves every requested control against what the camera offers, in the order they are
/// set: automatic modes first (a manual value is refused while its automatic mode is on), the
/// rest by name. Any unknown name or a value of the wrong kind is an error.
pub fn plan(
    requested: &BTreeMap<String, ControlSetting>,
    offered: &[ControlInfo],
) -> Result<Vec<Step>, ControlError> {
    let mut steps = Vec::with_capacity(requested.len());
    for (name, value) in requested {
        let Some(info) = find(name, offered) else {
            let mut names: Vec<String> = offered
                .iter()
                .filter(|c| c.kind != ControlKind::Other)
                .map(ControlInfo::name)
                .collect();
            names.sort();
            return Err(ControlError::Unknown {
                name: name.clone(),
                offered: if names.is_empty() {
                    "no controls".into()
                } else {
                    names.join(", ")
                },
            });
        };
        let v = resolve(info, value).map_err(|reason| ControlError::BadValue {
            name: name.clone(),
            reason,
        })?;
        steps.push(Step {
            name: name.clone(),
            info: info.clone(),
            requested: value.to_string(),
            value: v,
        });
    }
    // Stable: within each group the map's (name) order stays.
    steps.sort_by_key(|s| !is_automatic(&s.info));
    Ok(steps)
}

/// How a requested value ended up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Set, and reads back as requested.
    Set,
    /// Set, but the camera reads back another value (it rounded or clamped it).
    Differs,
    /// The camera refused it (or it is outside the range the camera gives).
    Refused,
}

/// One line of `sources[].controls` in health: requested vs actual.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ControlReadback {
    pub name: String,
    pub requested: String,
    /// The value read back (`None` when it could not be read).
    pub actual: Option<i64>,
    /// The menu item name of `actual`, for menus.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actual_item: Option<String>,
    pub outcome: Outcome,
    /// Why, when not `set`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

/// Sets every step in order and reads each back after all are set (a later control may change
/// an earlier one, and the report must say what the camera runs with).
pub fn apply(dev: &mut dyn ControlDevice, steps: &[Step]) -> Vec<ControlReadback> {
    let mut refused: Vec<Option<String>> = Vec::with_capacity(steps.len());
    for s in steps {
        let i = &s.info;
        let why = if s.info.read_only {
            Some("the control is read-only".to_string())
        } else if i.kind == ControlKind::Integer && !(i.minimum..=i.maximum).contains(&s.value) {
            Some(format!(
                "{} is outside the camera's range {} to {}",
                s.value, i.minimum, i.maximum
            ))
        } else {
            dev.set(i, s.value)
                .err()
                .map(|e| format!("the camera refused {}: {e}", s.value))
        };
        refused.push(why);
    }
    steps
        .iter()
        .zip(refused)
        .map(|(s, why)| {
            let actual = dev.get(s.info.id).ok();
            let (outcome, message) = match (why, actual) {
                (Some(m), _) => (Outcome::Refused, Some(m)),
                (None, Some(a)) if a == s.value => (Outcome::Set, None),
                (None, Some(a)) => (
                    Outcome::Differs,
                    Some(format!("set {}, the camera reads back {a}", s.value)),
                ),
                (None, None) => (
                    Outcome::Differs,
                    Some("set, but reading it back failed".to_string()),
                ),
            };
            ControlReadback {
                name: s.name.clone(),
                requested: s.requested.clone(),
                actual,
                actual_item: actual.and_then(|a| s.info.item_name(a).map(str::to_string)),
                outcome,
                message,
            }
        })
        .collect()
}

/// Warnings for health: an automatic focus or exposure the camera has and runs with (after
/// the config was applied), with the lines that turn it off; and every refused or differing
/// value. `current` reads a control's value now.
pub fn warnings(
    offered: &[ControlInfo],
    readback: &[ControlReadback],
    current: &mut dyn FnMut(u32) -> Option<i64>,
) -> Vec<String> {
    let mut out = Vec::new();
    for (auto_id, what, why) in [
        (
            CID_FOCUS_AUTO,
            "autofocus",
            "focus breathing changes the image scale",
        ),
        (
            CID_EXPOSURE_AUTO,
            "auto-exposure",
            "the brightness changes from frame to frame",
        ),
    ] {
        let (Some(info), Some(k)) = (
            offered.iter().find(|c| c.id == auto_id),
            known_by_id(auto_id),
        ) else {
            continue;
        };
        let Some(v) = current(auto_id) else { continue };
        if v == k.off {
            continue;
        }
        let manual = k
            .governs
            .first()
            .and_then(|g| offered.iter().find(|c| c.id == *g));
        let now = match info.item_name(v) {
            Some(item) => format!("{v} \"{item}\""),
            None => info.config_value(v),
        };
        let off = match info.item_name(k.off) {
            Some(item) => format!("{} (\"{item}\")", k.off),
            None => info.config_value(k.off),
        };
        let hint = match manual {
            Some(m) => format!(" and {} = <{} to {}>", m.name(), m.minimum, m.maximum),
            None => String::new(),
        };
        out.push(format!(
            "{what} is on ({} = {now}): {why}; set {} = {off}{hint} in [source.controls]",
            info.name(),
            info.name(),
        ));
    }
    for r in readback {
        if let Some(m) = &r.message {
            out.push(format!("control {} = {}: {m}", r.name, r.requested));
        }
    }
    out
}

/// Everything an open does with the controls: list what the camera offers, plan the request
/// against it, set it in order, read it back, and the warnings. An unknown name or a value of
/// the wrong kind is an error (the source is down with it); a refused value is a warning.
pub fn configure(
    dev: &mut dyn ControlDevice,
    requested: &BTreeMap<String, ControlSetting>,
) -> Result<(Vec<ControlReadback>, Vec<String>), ControlError> {
    let offered = dev.controls().map_err(|e| ControlError::Device {
        reason: e.to_string(),
    })?;
    let steps = plan(requested, &offered)?;
    let readback = apply(dev, &steps);
    let warnings = warnings(&offered, &readback, &mut |id| dev.get(id).ok());
    Ok((readback, warnings))
}

/// What `check-config` can say without a device: names of known controls take values of their
/// kind, menus their standard items; other names must look like `v4l2-ctl` names (a camera's
/// own extension controls are checked when it opens).
pub fn check(requested: &BTreeMap<String, ControlSetting>) -> Result<(), Problem> {
    for (name, value) in requested {
        let key = format!("source.controls.{name}");
        if name.is_empty() || config_name(name) != *name {
            return Err(Problem::new(
                key,
                format!("'{name}' is not a control name as `v4l2-ctl --list-ctrls` or `dispwatch cameras` prints it (lower case, words joined by '_')"),
            ));
        }
        let Some(k) = known_by_name(name) else {
            continue;
        };
        let info = ControlInfo {
            id: k.id,
            label: k.name.to_string(),
            kind: k.kind,
            minimum: i64::from(i32::MIN),
            maximum: i64::from(i32::MAX),
            step: 1,
            default: 0,
            menu: k.items.iter().map(|(i, n)| (*i, n.to_string())).collect(),
            inactive: false,
            read_only: false,
        };
        // A camera may add items to a standard menu; only the names are checked here.
        let menu_number = matches!((k.kind, value), (ControlKind::Menu, ControlSetting::Int(_)));
        if !menu_number {
            resolve(&info, value).map_err(|reason| Problem::new(key, reason))?;
        }
    }
    Ok(())
}

/// The `[source.controls]` lines for a camera: each settable control with its current value,
/// and its kind, range, default and menu items as comments (`dispwatch cameras DEVICE`).
pub fn config_lines(
    offered: &[ControlInfo],
    current: &mut dyn FnMut(u32) -> Option<i64>,
) -> String {
    let mut s = String::from("[source.controls]\n");
    for c in offered {
        let name = c.name();
        if c.kind == ControlKind::Other {
            s += &format!("# {name}: {} (not settable from the config)\n", c.label);
            continue;
        }
        let kind = match c.kind {
            ControlKind::Integer => {
                format!("integer {} to {} step {}", c.minimum, c.maximum, c.step)
            }
            ControlKind::Boolean => "boolean".to_string(),
            ControlKind::Menu | ControlKind::IntegerMenu => format!(
                "menu: {}",
                c.menu
                    .iter()
                    .map(|(i, n)| format!("{i} = \"{n}\""))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            ControlKind::Other => String::new(),
        };
        let mut flags = String::new();
        if c.inactive {
            flags += ", inactive now";
        }
        if c.read_only {
            flags += ", read-only";
        }
        let default = c.config_value(c.default);
        let line = match current(c.id) {
            Some(v) => {
                let item = c
                    .item_name(v)
                    .map(|n| format!(" \"{n}\";"))
                    .unwrap_or_default();
                format!(
                    "{name} = {}   #{item} {kind}; default {default}{flags}",
                    c.config_value(v)
                )
            }
            None => format!(
                "# {name} = ?   # {kind}; default {default}; current value unreadable{flags}"
            ),
        };
        s += &line;
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctl(
        id: u32,
        label: &str,
        kind: ControlKind,
        range: (i64, i64),
        menu: &[(i64, &str)],
    ) -> ControlInfo {
        ControlInfo {
            id,
            label: label.into(),
            kind,
            minimum: range.0,
            maximum: range.1,
            step: 1,
            default: range.0,
            menu: menu.iter().map(|(i, n)| (*i, n.to_string())).collect(),
            inactive: false,
            read_only: false,
        }
    }

    /// A typical UVC webcam (the names its driver gives).
    fn uvc() -> Vec<ControlInfo> {
        vec![
            ctl(BASE, "Brightness", ControlKind::Integer, (0, 255), &[]),
            ctl(CID_GAIN, "Gain", ControlKind::Integer, (0, 255), &[]),
            ctl(
                BASE + 24,
                "Power Line Frequency",
                ControlKind::Menu,
                (0, 2),
                &[(0, "Disabled"), (1, "50 Hz"), (2, "60 Hz")],
            ),
            ctl(
                CID_EXPOSURE_AUTO,
                "Auto Exposure",
                ControlKind::Menu,
                (0, 3),
                &[(1, "Manual Mode"), (3, "Aperture Priority Mode")],
            ),
            ctl(
                CID_EXPOSURE_ABSOLUTE,
                "Exposure Time, Absolute",
                ControlKind::Integer,
                (3, 2047),
                &[],
            ),
            ctl(
                CID_FOCUS_ABSOLUTE,
                "Focus, Absolute",
                ControlKind::Integer,
                (0, 250),
                &[],
            ),
            ctl(
                CID_FOCUS_AUTO,
                "Focus, Automatic Continuous",
                ControlKind::Boolean,
                (0, 1),
                &[],
            ),
        ]
    }

    /// A fake camera: values by id, a log of what was set in which order; it refuses a manual
    /// focus or exposure while the automatic mode is on (as UVC cameras do), and `quirk` lets
    /// it round a value.
    struct Fake {
        offered: Vec<ControlInfo>,
        values: BTreeMap<u32, i64>,
        log: Vec<String>,
        round_to: Option<(u32, i64)>,
    }

    impl Fake {
        fn new() -> Self {
            let values = [
                (CID_FOCUS_AUTO, 1),
                (CID_EXPOSURE_AUTO, 3),
                (CID_FOCUS_ABSOLUTE, 0),
                (CID_EXPOSURE_ABSOLUTE, 156),
                (CID_GAIN, 0),
                (BASE + 24, 2),
                (BASE, 128),
            ]
            .into_iter()
            .collect();
            Self {
                offered: uvc(),
                values,
                log: Vec::new(),
                round_to: None,
            }
        }
    }

    impl ControlDevice for Fake {
        fn controls(&mut self) -> std::io::Result<Vec<ControlInfo>> {
            Ok(self.offered.clone())
        }
        fn get(&mut self, id: u32) -> std::io::Result<i64> {
            self.values
                .get(&id)
                .copied()
                .ok_or_else(|| std::io::Error::from_raw_os_error(22))
        }
        fn set(&mut self, info: &ControlInfo, value: i64) -> std::io::Result<()> {
            let blocked = (info.id == CID_FOCUS_ABSOLUTE && self.values[&CID_FOCUS_AUTO] == 1)
                || (info.id == CID_EXPOSURE_ABSOLUTE && self.values[&CID_EXPOSURE_AUTO] != 1);
            if blocked {
                return Err(std::io::Error::from_raw_os_error(13));
            }
            let v = match self.round_to {
                Some((id, step)) if id == info.id => value / step * step,
                _ => value,
            };
            self.log.push(info.name());
            self.values.insert(info.id, v);
            Ok(())
        }
    }

    fn req(pairs: &[(&str, ControlSetting)]) -> BTreeMap<String, ControlSetting> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect()
    }

    #[test]
    fn names_are_the_ones_v4l2_ctl_prints() {
        assert_eq!(
            config_name("Focus, Automatic Continuous"),
            "focus_automatic_continuous"
        );
        assert_eq!(
            config_name("Exposure Time, Absolute"),
            "exposure_time_absolute"
        );
        assert_eq!(
            config_name("White Balance Temperature, Auto"),
            "white_balance_temperature_auto"
        );
        assert_eq!(config_name("  Gain (dB) "), "gain_db");
        assert_eq!(config_name("LED1 Mode"), "led1_mode");
    }

    #[test]
    fn automatic_modes_are_set_before_their_manual_values() {
        let offered = uvc();
        // By name the manual values come first; the plan turns the modes off first.
        let steps = plan(
            &req(&[
                ("exposure_time_absolute", ControlSetting::Int(250)),
                ("focus_absolute", ControlSetting::Int(30)),
                ("auto_exposure", ControlSetting::Name("manual mode".into())),
                ("focus_automatic_continuous", ControlSetting::Bool(false)),
                ("gain", ControlSetting::Int(10)),
            ]),
            &offered,
        )
        .unwrap();
        let order: Vec<&str> = steps.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            order,
            [
                "auto_exposure",
                "focus_automatic_continuous",
                "exposure_time_absolute",
                "focus_absolute",
                "gain"
            ]
        );
        let mut cam = Fake::new();
        let report = apply(&mut cam, &steps);
        assert!(
            report.iter().all(|r| r.outcome == Outcome::Set),
            "{report:?}"
        );
        assert_eq!(cam.values[&CID_FOCUS_ABSOLUTE], 30);
        assert_eq!(cam.values[&CID_EXPOSURE_ABSOLUTE], 250);
        assert_eq!(report[0].actual_item.as_deref(), Some("Manual Mode"));
        // Set in the wrong order, the same camera refuses the manual values.
        let mut cam = Fake::new();
        let mut reversed = steps.clone();
        reversed.reverse();
        let report = apply(&mut cam, &reversed);
        let focus = report.iter().find(|r| r.name == "focus_absolute").unwrap();
        assert_eq!(focus.outcome, Outcome::Refused);
        assert!(
            focus.message.as_deref().unwrap().contains("refused 30"),
            "{focus:?}"
        );
    }

    #[test]
    fn menus_take_a_number_or_an_item_name_and_older_names_work() {
        let offered = uvc();
        let s = plan(
            &req(&[("power_line_frequency", ControlSetting::Name("50 Hz".into()))]),
            &offered,
        )
        .unwrap();
        assert_eq!(s[0].value, 1);
        let s = plan(
            &req(&[("power_line_frequency", ControlSetting::Int(2))]),
            &offered,
        )
        .unwrap();
        assert_eq!(s[0].value, 2);
        let e = plan(
            &req(&[(
                "power_line_frequency",
                ControlSetting::Name("100 Hz".into()),
            )]),
            &offered,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("source.controls.power_line_frequency")
                && e.contains("\"100 Hz\"")
                && e.contains("1 \"50 Hz\""),
            "{e}"
        );
        // Item 0 is not one this camera offers for auto_exposure.
        let e = plan(&req(&[("auto_exposure", ControlSetting::Int(0))]), &offered)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("0 is not one of the items") && e.contains("3 \"Aperture Priority Mode\""),
            "{e}"
        );
        // The names of kernels before 5.x still find the control by its id.
        let s = plan(
            &req(&[
                ("focus_auto", ControlSetting::Int(0)),
                ("exposure_auto", ControlSetting::Int(1)),
            ]),
            &offered,
        )
        .unwrap();
        assert_eq!(
            s.iter().map(|s| s.info.id).collect::<Vec<_>>(),
            [CID_EXPOSURE_AUTO, CID_FOCUS_AUTO]
        );
        let e = plan(&req(&[("gain", ControlSetting::Bool(true))]), &offered)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not an integer") && e.contains("0 to 255"),
            "{e}"
        );
    }

    #[test]
    fn an_unknown_name_lists_what_the_camera_offers() {
        let e = plan(
            &req(&[("focus_automatic", ControlSetting::Bool(false))]),
            &uvc(),
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("source.controls.focus_automatic: the camera has no such control"),
            "{e}"
        );
        assert!(e.contains("auto_exposure, brightness, exposure_time_absolute, focus_absolute, focus_automatic_continuous, gain, power_line_frequency"), "{e}");
    }

    #[test]
    fn readback_reports_requested_actual_and_refusals() {
        let mut cam = Fake::new();
        cam.round_to = Some((CID_EXPOSURE_ABSOLUTE, 100));
        let steps = plan(
            &req(&[
                ("auto_exposure", ControlSetting::Int(1)),
                ("exposure_time_absolute", ControlSetting::Int(250)),
                ("focus_absolute", ControlSetting::Int(999)),
                ("brightness", ControlSetting::Int(100)),
            ]),
            &cam.offered.clone(),
        )
        .unwrap();
        let r = apply(&mut cam, &steps);
        let by = |n: &str| r.iter().find(|x| x.name == n).unwrap().clone();
        let exp = by("exposure_time_absolute");
        assert_eq!((exp.outcome, exp.actual), (Outcome::Differs, Some(200)));
        assert!(exp.message.unwrap().contains("reads back 200"));
        let focus = by("focus_absolute");
        assert_eq!(focus.outcome, Outcome::Refused);
        assert!(
            focus.message.as_deref().unwrap().contains("0 to 250"),
            "{focus:?}"
        );
        assert_eq!(focus.actual, Some(0));
        assert_eq!(by("brightness").outcome, Outcome::Set);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json[0]["requested"], "1");
        assert_eq!(json[0]["actual_item"], "Manual Mode");
        assert_eq!(json[1]["name"], "brightness");
        assert_eq!(json[2]["outcome"], "differs");
        // Refusals and differences are warnings, not errors.
        let offered = cam.offered.clone();
        let w = warnings(&offered, &r, &mut |id| cam.get(id).ok());
        assert!(
            w.iter().any(|w| w.contains("focus_absolute = 999")),
            "{w:?}"
        );
        assert!(
            w.iter().any(|w| w.contains("exposure_time_absolute = 250")),
            "{w:?}"
        );
    }

    #[test]
    fn automatic_focus_and_exposure_left_on_are_warnings_with_the_fix() {
        let mut cam = Fake::new();
        let offered = cam.offered.clone();
        let w = warnings(&offered, &[], &mut |id| cam.get(id).ok());
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(
            w[0].starts_with("autofocus is on (focus_automatic_continuous = true)"),
            "{w:?}"
        );
        assert!(
            w[0].contains("set focus_automatic_continuous = false and focus_absolute = <0 to 250>"),
            "{w:?}"
        );
        assert!(
            w[1].contains("auto-exposure is on (auto_exposure = 3 \"Aperture Priority Mode\")"),
            "{w:?}"
        );
        assert!(
            w[1].contains(
                "set auto_exposure = 1 (\"Manual Mode\") and exposure_time_absolute = <3 to 2047>"
            ),
            "{w:?}"
        );
        let steps = plan(
            &req(&[
                ("auto_exposure", ControlSetting::Int(1)),
                ("focus_automatic_continuous", ControlSetting::Bool(false)),
            ]),
            &offered,
        )
        .unwrap();
        let r = apply(&mut cam, &steps);
        assert!(warnings(&offered, &r, &mut |id| cam.get(id).ok()).is_empty());
        // A camera without them (a fixed-focus board camera) has no warning.
        let plain = vec![ctl(CID_GAIN, "Gain", ControlKind::Integer, (0, 10), &[])];
        assert!(warnings(&plain, &[], &mut |_| Some(1)).is_empty());
    }

    #[test]
    fn configure_sets_again_on_every_open_and_reports() {
        let mut cam = Fake::new();
        let want = req(&[
            ("focus_automatic_continuous", ControlSetting::Bool(false)),
            ("focus_absolute", ControlSetting::Int(40)),
        ]);
        let (r, w) = configure(&mut cam, &want).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(cam.values[&CID_FOCUS_ABSOLUTE], 40);
        // Exposure was left on automatic: one warning, saying how to turn it off.
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].starts_with("auto-exposure is on"), "{w:?}");
        // A reconnected camera comes back with its defaults; the next open sets them again.
        cam.values.insert(CID_FOCUS_AUTO, 1);
        cam.values.insert(CID_FOCUS_ABSOLUTE, 0);
        cam.log.clear();
        configure(&mut cam, &want).unwrap();
        assert_eq!(cam.log, ["focus_automatic_continuous", "focus_absolute"]);
        assert_eq!(cam.values[&CID_FOCUS_ABSOLUTE], 40);
        let e = configure(&mut cam, &req(&[("zoom", ControlSetting::Int(1))])).unwrap_err();
        assert!(matches!(e, ControlError::Unknown { .. }), "{e}");
    }

    #[test]
    fn check_config_knows_the_standard_controls() {
        assert!(check(&req(&[
            ("focus_automatic_continuous", ControlSetting::Bool(false)),
            ("auto_exposure", ControlSetting::Name("Manual Mode".into())),
            ("power_line_frequency", ControlSetting::Int(1)),
            ("exposure_time_absolute", ControlSetting::Int(250)),
            ("some_extension_control", ControlSetting::Int(3)),
        ]))
        .is_ok());
        let e = check(&req(&[(
            "focus_automatic_continuous",
            ControlSetting::Name("off".into()),
        )]))
        .unwrap_err();
        assert_eq!(e.key, "source.controls.focus_automatic_continuous");
        assert!(e.message.contains("true or false"), "{e}");
        let e = check(&req(&[(
            "auto_exposure",
            ControlSetting::Name("Manual".into()),
        )]))
        .unwrap_err();
        assert!(e.message.contains("1 \"Manual Mode\""), "{e}");
        let e = check(&req(&[(
            "exposure_time_absolute",
            ControlSetting::Bool(true),
        )]))
        .unwrap_err();
        assert!(e.message.contains("not an integer"), "{e}");
        let e = check(&req(&[("Focus Absolute", ControlSetting::Int(3))])).unwrap_err();
        assert!(e.message.contains("lower case"), "{e}");
    }

    #[test]
    fn config_lines_are_what_the_config_takes() {
        let mut cam = Fake::new();
        let offered = cam.offered.clone();
        let text = config_lines(&offered, &mut |id| cam.get(id).ok());
        assert!(text.starts_with("[source.controls]\n"), "{text}");
        assert!(
            text.contains("focus_automatic_continuous = true   # boolean; default false"),
            "{text}"
        );
        assert!(text.contains("auto_exposure = 3   # \"Aperture Priority Mode\"; menu: 1 = \"Manual Mode\", 3 = \"Aperture Priority Mode\"; default 0"), "{text}");
        assert!(
            text.contains("exposure_time_absolute = 156   # integer 3 to 2047 step 1"),
            "{text}"
        );
        // The lines parse as the section they claim to be and plan against the same camera.
        let parsed: toml::Table = toml::from_str(&text).unwrap();
        let controls: BTreeMap<String, ControlSetting> =
            parsed["source"]["controls"].clone().try_into().unwrap();
        assert_eq!(controls.len(), offered.len());
        assert!(plan(&controls, &offered).is_ok());
    }
}
