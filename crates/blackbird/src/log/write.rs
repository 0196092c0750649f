//! Writing the official CSV files byte-compatibly with the dataset (Python float formatting).

use super::*;

/// [`load_flight`] has sign-aligned quaternions).
pub fn write_flight(dir: &Path, flight: &Flight) -> Result<(), WriteError> {
    let mkdir = |p: &Path| std::fs::create_dir_all(p).map_err(|source| WriteError::Io { path: p.to_owned(), source });
    mkdir(dir)?;
    write_poses(&dir.join(POSES_FILE), &flight.poses)?;
    if flight.rpm.is_some() || flight.imu.is_some() {
        mkdir(&dir.join("csv"))?;
    }
    if let Some(rpm) = &flight.rpm {
        write_rotor_rpm(&dir.join(RPM_FILE), rpm)?;
    }
    if let Some(imu) = &flight.imu {
        write_imu(&dir.join(IMU_FILE), imu)?;
    }
    if let Some(offset) = flight.offset {
        write_offset(&dir.join(OFFSET_FILE), offset)?;
    }
    Ok(())
}

fn create(path: &Path) -> Result<BufWriter<File>, WriteError> {
    File::create(path).map(BufWriter::new).map_err(|source| WriteError::Io { path: path.to_owned(), source })
}

fn finish(path: &Path, mut w: BufWriter<File>, text: &str) -> Result<(), WriteError> {
    w.write_all(text.as_bytes())
        .and_then(|_| w.flush())
        .map_err(|source| WriteError::Io { path: path.to_owned(), source })
}

fn check_row(path: &Path, index: usize, t_us: i64, prev: Option<i64>, values: &[f64]) -> Result<(), WriteError> {
    let invalid = |what, value: String| WriteError::Invalid { path: path.to_owned(), what, index, value };
    if t_us < 0 || prev.is_some_and(|p| t_us <= p) {
        return Err(invalid("timestamp", t_us.to_string()));
    }
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(invalid("a value", v.to_string()));
    }
    Ok(())
}

/// Writes `groundTruthPoses.csv`: `t_us` then seven `%f` values each right-aligned to 16
/// characters after its comma, LF line ends (the official formatting).
pub fn write_poses(path: &Path, poses: &[Pose]) -> Result<(), WriteError> {
    let w = create(path)?;
    let mut text = String::with_capacity(poses.len() * 130);
    for (i, p) in poses.iter().enumerate() {
        let vals = [
            p.position_ned[0],
            p.position_ned[1],
            p.position_ned[2],
            p.q_body_to_ned[0],
            p.q_body_to_ned[1],
            p.q_body_to_ned[2],
            p.q_body_to_ned[3],
        ];
        check_row(path, i, p.t_us, i.checked_sub(1).map(|j| poses[j].t_us), &vals)?;
        let _ = write!(text, "{}", p.t_us);
        for v in vals {
            let _ = write!(text, ",{v:>16.6}");
        }
        text.push('\n');
    }
    finish(path, w, &text)
}

/// `rosbagTimestamp,,seq,,secs,nsecs,` — the common start of a ROS-bag CSV row.
fn ros_row_start(text: &mut String, t_us: i64, seq: usize) {
    let (secs, nsecs) = (t_us / 1_000_000, (t_us % 1_000_000) * 1000);
    let _ = write!(text, "{},,{seq},,{secs},{nsecs},", t_us * 1000);
}

/// Writes `csv/blackbird_slash_rotor_rpm.csv` in the layout of the official converter: the
/// 21-field header, 17-field rows with `seq` counting from 1, every per-rotor sample stamp equal
/// to the message stamp, the rpm list quoted with Python `repr` floats, CRLF line ends.
pub fn write_rotor_rpm(path: &Path, rows: &[RotorRpm]) -> Result<(), WriteError> {
    let w = create(path)?;
    let mut text = String::with_capacity(rows.len() * 220);
    text.push_str(RPM_HEADER);
    text.push_str("\r\n");
    for (i, r) in rows.iter().enumerate() {
        let vals = r.rpm.map(f64::from);
        check_row(path, i, r.t_us, i.checked_sub(1).map(|j| rows[j].t_us), &vals)?;
        ros_row_start(&mut text, r.t_us, i + 1);
        let (secs, nsecs) = (r.t_us / 1_000_000, (r.t_us % 1_000_000) * 1000);
        text.push_str("\"\"\"0\"\"\",");
        for _ in 0..4 {
            let _ = write!(text, ",{secs},{nsecs}");
        }
        let list: Vec<String> = vals.iter().map(|v| py_repr(*v)).collect();
        let _ = write!(text, ",\"[{}]\"\r\n", list.join(", "));
    }
    finish(path, w, &text)
}

/// Writes `csv/blackbird_slash_imu.csv` in the layout of the official converter (23 fields,
/// zero orientation, the `settings.json` covariances, Python 2 `str` floats, CRLF).
pub fn write_imu(path: &Path, rows: &[Imu]) -> Result<(), WriteError> {
    const ZERO_COV: &str = "\"[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\"";
    const GYRO_COV: &str = "\"[0.0001, 0.0, 0.0, 0.0, 0.0001, 0.0, 0.0, 0.0, 0.0001]\"";
    const ACCEL_COV: &str = "\"[0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01]\"";
    let w = create(path)?;
    let mut text = String::with_capacity(rows.len() * 330);
    text.push_str(IMU_HEADER);
    text.push_str("\r\n");
    for (i, r) in rows.iter().enumerate() {
        let vals = [r.gyro_imu, r.accel_imu].concat();
        check_row(path, i, r.t_us, i.checked_sub(1).map(|j| rows[j].t_us), &vals)?;
        ros_row_start(&mut text, r.t_us, i + 1);
        let g: Vec<String> = r.gyro_imu.iter().map(|v| py2_str(*v)).collect();
        let a: Vec<String> = r.accel_imu.iter().map(|v| py2_str(*v)).collect();
        let _ = write!(
            text,
            "\"\"\"imu\"\"\",,0.0,0.0,0.0,0.0,{ZERO_COV},,{},{GYRO_COV},,{},{ACCEL_COV}\r\n",
            g.join(","),
            a.join(",")
        );
    }
    finish(path, w, &text)
}

/// Writes `flightNormalizationOffset.csv`: `x,y,z` with `%f`, LF.
pub fn write_offset(path: &Path, offset: [f64; 3]) -> Result<(), WriteError> {
    check_row(path, 0, 0, None, &offset)?;
    let w = create(path)?;
    let text = format!("{:.6},{:.6},{:.6}\n", offset[0], offset[1], offset[2]);
    finish(path, w, &text)
}

/// Splits Rust's shortest/rounded scientific form `d.ddde±x` into (sign, digits, exponent),
/// where the value is `0.d1d2d3... × 10^(exponent+1)`, i.e. `d1.d2d3... × 10^exponent`.
fn sci_parts(s: &str) -> (bool, String, i32) {
    let (mant, exp) = s.split_once('e').expect("`{:e}` output has an exponent");
    let neg = mant.starts_with('-');
    let digits: String = mant.chars().filter(|c| c.is_ascii_digit()).collect();
    (neg, digits, exp.parse().expect("integer exponent"))
}

/// Lays out significant `digits` (no trailing zeros needed) with decimal exponent `exp` the way
/// CPython does: fixed notation when `-4 <= exp < fixed_limit`, else `d.ddde±XX`.
fn py_layout(neg: bool, digits: &str, exp: i32, fixed_limit: i32, add_dot_zero: bool) -> String {
    let digits = digits.trim_end_matches('0');
    let digits = if digits.is_empty() { "0" } else { digits };
    let mut out = String::new();
    if neg {
        out.push('-');
    }
    if (-4..fixed_limit).contains(&exp) {
        if exp < 0 {
            out.push_str("0.");
            out.extend(std::iter::repeat_n('0', (-exp - 1) as usize));
            out.push_str(digits);
        } else {
            let int_len = exp as usize + 1;
            if digits.len() <= int_len {
                out.push_str(digits);
                out.extend(std::iter::repeat_n('0', int_len - digits.len()));
                if add_dot_zero {
                    out.push_str(".0");
                }
            } else {
                out.push_str(&digits[..int_len]);
                out.push('.');
                out.push_str(&digits[int_len..]);
            }
        }
    } else {
        out.push_str(&digits[..1]);
        if digits.len() > 1 {
            out.push('.');
            out.push_str(&digits[1..]);
        }
        let _ = write!(out, "e{}{:02}", if exp < 0 { '-' } else { '+' }, exp.abs());
    }
    out
}

/// Python 3 / Python 2.7 `repr(float)`: the shortest string that reads back to the same double.
pub fn py_repr(v: f64) -> String {
    if v == 0.0 {
        return if v.is_sign_negative() { "-0.0".into() } else { "0.0".into() };
    }
    let (neg, digits, exp) = sci_parts(&format!("{v:e}"));
    py_layout(neg, &digits, exp, 16, true)
}

/// Python 2 `str(float)`: `%.12g`, with `.0` added when the result looks like an integer.
pub fn py2_str(v: f64) -> String {
    if v == 0.0 {
        return if v.is_sign_negative() { "-0.0".into() } else { "0.0".into() };
    }
    let (neg, digits, exp) = sci_parts(&format!("{v:.11e}"));
    py_layout(neg, &digits, exp, 12, true)
}
