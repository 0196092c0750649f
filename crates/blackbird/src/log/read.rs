//! Reading the official CSV files, with errors that name the file, line and field.

use super::*;

struct CsvFile {
    bytes: Vec<u8>,
    newlines: Vec<usize>,
}

impl CsvFile {
    fn read(path: &Path) -> Result<CsvFile, LoadError> {
        let bytes = std::fs::read(path).map_err(|source| LoadError::Io { path: path.to_owned(), source })?;
        let newlines = bytes.iter().enumerate().filter_map(|(i, b)| (*b == b'\n').then_some(i)).collect();
        Ok(CsvFile { bytes, newlines })
    }

    /// 1-based line of the record starting at `byte` (skipping the previous record's line end,
    /// which the csv crate may not have consumed yet).
    fn line_at(&self, byte: u64) -> u64 {
        let mut b = byte as usize;
        while b < self.bytes.len() && matches!(self.bytes[b], b'\r' | b'\n') {
            b += 1;
        }
        self.newlines.partition_point(|&n| n < b) as u64 + 1
    }
}

/// Iterates the records of a CSV file with their 1-based line numbers, stopping at the first
/// error. Any line end is accepted; ragged rows are allowed here (the rpm rows are shorter
/// than their header) and the callers check field counts themselves, to name the line.
fn for_each_record(
    path: &Path,
    mut f: impl FnMut(u64, &csv::StringRecord) -> Result<(), LoadError>,
) -> Result<(), LoadError> {
    let file = CsvFile::read(path)?;
    let mut reader =
        csv::ReaderBuilder::new().has_headers(false).flexible(true).trim(csv::Trim::All).from_reader(&file.bytes[..]);
    let mut record = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut record) {
            Ok(false) => return Ok(()),
            Ok(true) => {
                let line = file.line_at(record.position().map_or(0, |p| p.byte()));
                f(line, &record)?;
            }
            Err(e) => {
                let line = e.position().map_or(0, |p| file.line_at(p.byte()));
                let message = match e.into_kind() {
                    csv::ErrorKind::Utf8 { err, .. } => {
                        format!("field {} is not valid UTF-8 text; the file is corrupt", err.field())
                    }
                    other => format!("{other:?}"),
                };
                return Err(LoadError::Parse { path: path.to_owned(), line, field: None, field_name: "", message });
            }
        }
    }
}

struct RowCtx<'a> {
    path: &'a Path,
    line: u64,
}

impl RowCtx<'_> {
    fn err(&self, field: Option<usize>, field_name: &'static str, message: String) -> LoadError {
        LoadError::Parse { path: self.path.to_owned(), line: self.line, field, field_name, message }
    }

    fn expect_fields(&self, record: &csv::StringRecord, n: usize, what: &str) -> Result<(), LoadError> {
        if record.len() != n {
            return Err(self.err(
                None,
                "",
                format!("expected {n} fields ({what}), found {}; the file is malformed or truncated", record.len()),
            ));
        }
        Ok(())
    }

    fn int(&self, record: &csv::StringRecord, i: usize, name: &'static str) -> Result<i64, LoadError> {
        let s = &record[i];
        s.parse::<i64>().map_err(|e| self.err(Some(i), name, format!("`{s}` is not an integer ({e})")))
    }

    fn float(&self, record: &csv::StringRecord, i: usize, name: &'static str) -> Result<f64, LoadError> {
        let s = &record[i];
        let v = s.parse::<f64>().map_err(|e| self.err(Some(i), name, format!("`{s}` is not a number ({e})")))?;
        if !v.is_finite() {
            return Err(self.err(Some(i), name, format!("`{s}` is not finite")));
        }
        Ok(v)
    }

    fn increasing(&self, prev: Option<i64>, t: i64, field: usize, name: &'static str) -> Result<(), LoadError> {
        if t < 0 {
            return Err(self.err(Some(field), name, format!("timestamp {t} is negative")));
        }
        if let Some(p) = prev {
            if t <= p {
                return Err(self.err(
                    Some(field),
                    name,
                    format!("timestamp {t} does not increase (previous row: {p}); rows must be in time order"),
                ));
            }
        }
        Ok(())
    }
}

const POSE_NAMES: [&str; 8] = ["t_us", "px", "py", "pz", "qw", "qx", "qy", "qz"];

/// Reads `groundTruthPoses.csv` exactly as written (quaternion signs as in the file).
pub fn read_poses(path: &Path) -> Result<Vec<Pose>, LoadError> {
    let mut poses: Vec<Pose> = Vec::new();
    for_each_record(path, |line, rec| {
        let ctx = RowCtx { path, line };
        ctx.expect_fields(rec, 8, "t_us, px, py, pz, qw, qx, qy, qz")?;
        let t_us = ctx.int(rec, 0, POSE_NAMES[0])?;
        ctx.increasing(poses.last().map(|p| p.t_us), t_us, 0, POSE_NAMES[0])?;
        let mut v = [0.0; 7];
        for (k, slot) in v.iter_mut().enumerate() {
            *slot = ctx.float(rec, k + 1, POSE_NAMES[k + 1])?;
        }
        let q = [v[3], v[4], v[5], v[6]];
        let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        // The official values are printed with 6 decimals, so a unit quaternion reads back with
        // a norm within a few 1e-6 of 1; anything far off is a corrupt row, not rounding.
        if (norm - 1.0).abs() > 1e-3 {
            return Err(ctx.err(Some(4), "qw", format!("quaternion norm is {norm:.6}, expected 1")));
        }
        poses.push(Pose { t_us, position_ned: [v[0], v[1], v[2]], q_body_to_ned: q });
        Ok(())
    })?;
    if poses.is_empty() {
        return Err(LoadError::Empty { path: path.to_owned() });
    }
    Ok(poses)
}

/// Checks the header row of a ROS-bag CSV file.
fn check_header(ctx: &RowCtx, rec: &csv::StringRecord, header: &str) -> Result<(), LoadError> {
    let want: Vec<&str> = header.split(',').collect();
    if rec.len() != want.len() || rec.get(0) != Some(want[0]) || rec.get(want.len() - 1) != want.last().copied() {
        return Err(ctx.err(
            None,
            "",
            format!(
                "expected the {}-field header `{}...`, found {} fields starting `{}`",
                want.len(),
                want[0],
                rec.len(),
                rec.get(0).unwrap_or("")
            ),
        ));
    }
    Ok(())
}

/// Converts a `rosbagTimestamp` in ns to µs, rounding to the nearest µs.
fn ns_to_us(ns: i64) -> i64 {
    (ns + 500).div_euclid(1000)
}

/// Reads a ROS-bag CSV of timestamped rows: checks the header and each row's field count,
/// converts `rosbagTimestamp` to µs and requires it to increase, then `parse`s the rest of the
/// row (given its time); an empty file is an error.
fn read_rosbag_rows<T>(
    path: &Path,
    header: &str,
    row_fields: usize,
    what: &str,
    t_us_of: fn(&T) -> i64,
    mut parse: impl FnMut(&RowCtx, &csv::StringRecord, i64) -> Result<T, LoadError>,
) -> Result<Vec<T>, LoadError> {
    let mut rows: Vec<T> = Vec::new();
    let mut saw_header = false;
    for_each_record(path, |line, rec| {
        let ctx = RowCtx { path, line };
        if !saw_header {
            saw_header = true;
            return check_header(&ctx, rec, header);
        }
        ctx.expect_fields(rec, row_fields, what)?;
        let t_us = ns_to_us(ctx.int(rec, 0, "rosbagTimestamp")?);
        ctx.increasing(rows.last().map(t_us_of), t_us, 0, "rosbagTimestamp")?;
        rows.push(parse(&ctx, rec, t_us)?);
        Ok(())
    })?;
    if rows.is_empty() {
        return Err(LoadError::Empty { path: path.to_owned() });
    }
    Ok(rows)
}

/// Reads `csv/blackbird_slash_rotor_rpm.csv`.
pub fn read_rotor_rpm(path: &Path) -> Result<Vec<RotorRpm>, LoadError> {
    read_rosbag_rows(
        path,
        RPM_HEADER,
        RPM_ROW_FIELDS,
        "ROS-bag rotor_rpm row",
        |r: &RotorRpm| r.t_us,
        |ctx, rec, t_us| {
            let field = RPM_ROW_FIELDS - 1;
            let list = &rec[field];
            let inner = list
                .strip_prefix('[')
                .and_then(|s| s.strip_suffix(']'))
                .ok_or_else(|| ctx.err(Some(field), "rpm", format!("`{list}` is not a bracketed list")))?;
            let mut rpm = [0f32; 4];
            let mut n = 0;
            for part in inner.split(',') {
                let part = part.trim();
                if n >= 4 {
                    return Err(ctx.err(Some(field), "rpm", format!("more than 4 values in `{list}`")));
                }
                let v: f32 =
                    part.parse().map_err(|e| ctx.err(Some(field), "rpm", format!("`{part}` is not a number ({e})")))?;
                if !v.is_finite() {
                    return Err(ctx.err(Some(field), "rpm", format!("`{part}` is not finite")));
                }
                rpm[n] = v;
                n += 1;
            }
            if n != 4 {
                return Err(ctx.err(Some(field), "rpm", format!("expected 4 values, found {n} in `{list}`")));
            }
            Ok(RotorRpm { t_us, rpm })
        },
    )
}

/// Reads `csv/blackbird_slash_imu.csv`.
pub fn read_imu(path: &Path) -> Result<Vec<Imu>, LoadError> {
    const NAMES: [&str; 6] = ["gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z"];
    const FIELDS: [usize; 6] = [14, 15, 16, 19, 20, 21];
    read_rosbag_rows(
        path,
        IMU_HEADER,
        IMU_ROW_FIELDS,
        "ROS-bag imu row",
        |r: &Imu| r.t_us,
        |ctx, rec, t_us| {
            let mut v = [0.0; 6];
            for k in 0..6 {
                v[k] = ctx.float(rec, FIELDS[k], NAMES[k])?;
            }
            Ok(Imu { t_us, gyro_imu: [v[0], v[1], v[2]], accel_imu: [v[3], v[4], v[5]] })
        },
    )
}

/// Reads `flightNormalizationOffset.csv` (one `x,y,z` row).
pub fn read_offset(path: &Path) -> Result<[f64; 3], LoadError> {
    let mut out = None;
    for_each_record(path, |line, rec| {
        let ctx = RowCtx { path, line };
        if out.is_some() {
            return Err(ctx.err(None, "", "expected a single `x,y,z` row".into()));
        }
        ctx.expect_fields(rec, 3, "x, y, z")?;
        out = Some([ctx.float(rec, 0, "x")?, ctx.float(rec, 1, "y")?, ctx.float(rec, 2, "z")?]);
        Ok(())
    })?;
    out.ok_or_else(|| LoadError::Empty { path: path.to_owned() })
}

// ---------------------------------------------------------------------------------------------
