//! `dispwatch export --modes`: a target's stored mode history (one row per mode and
//! vibration update, `mode` = rank by frequency, 0 = lowest) as CSV or JSON.

use crate::store::modes::ModeRow;

use super::rfc3339;

/// Header of `export --modes` as CSV.
pub const HEADER: &str = "time,wall_time_ms,source_time_s,target,mode,frequency_hz,frequency_sd_hz,damping,damping_sd,damping_method,amplitude_rms,unit,axis,snr";

/// One CSV line (empty where a value is missing).
pub fn csv(r: &ModeRow) -> String {
    let f = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x:.6}"));
    // A target name with a comma or quote is quoted, as RFC 4180 says.
    let name = if r.target.contains([',', '"', '\n']) {
        format!("\"{}\"", r.target.replace('"', "\"\""))
    } else {
        r.target.clone()
    };
    format!(
        "{},{},{:.4},{name},{},{},{},{},{},{},{},{},{},{}",
        rfc3339(r.wall_time_ms),
        r.wall_time_ms,
        r.source_time_s,
        r.mode,
        f(r.frequency_hz),
        f(r.frequency_sd_hz),
        f(r.damping),
        f(r.damping_sd),
        r.damping_method,
        f(r.amplitude_rms),
        r.unit,
        r.axis,
        f(r.snr),
    )
}

/// One JSON object.
pub fn json(r: &ModeRow) -> serde_json::Value {
    let mut v = serde_json::to_value(r).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert("time".into(), rfc3339(r.wall_time_ms).into());
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_has_every_column() {
        let r = ModeRow {
            wall_time_ms: 1_700_000_000_000,
            source_time_s: 12.5,
            target: "span,1".into(),
            mode: 1,
            frequency_hz: Some(2.2),
            frequency_sd_hz: Some(0.001),
            damping: None,
            damping_sd: None,
            damping_method: "none".into(),
            amplitude_rms: Some(0.15),
            axis: "y".into(),
            snr: Some(40.0),
            unit: "mm".into(),
        };
        let line = csv(&r);
        assert_eq!(
            line,
            "2023-11-14T22:13:20.000Z,1700000000000,12.5000,\"span,1\",1,2.200000,0.001000,,,none,0.150000,mm,y,40.000000"
        );
        assert_eq!(HEADER.split(',').count(), 14);
        assert_eq!(json(&r)["frequency_hz"], 2.2);
    }
}
