//! PX4 ULog (`.ulg`) through `yule_log`'s streaming parser: the three topics training needs,
//! by field name, so that a log of any PX4 version with those fields reads.

use super::{assemble, FlightLogError, LogSummary, Stream};
use blackbird::log::Flight;
use std::io::BufReader;
use std::path::Path;
use yule_log::builder::ULogParserBuilder;
use yule_log::model::inst::{FieldValue, Format};
use yule_log::model::msg::UlogMessage;

const POSITION: &str = "vehicle_local_position";
const ATTITUDE: &str = "vehicle_attitude";
const ESC: &str = "esc_status";

/// The field `name` of `f`.
fn field<'a>(f: &'a Format, name: &str) -> Option<&'a FieldValue> {
    f.fields.iter().find(|x| &*x.name == name).map(|x| &x.value)
}

fn scalar(v: &FieldValue) -> Option<f64> {
    match v {
        FieldValue::ScalarF32(x) => Some(f64::from(*x)),
        FieldValue::ScalarF64(x) => Some(*x),
        FieldValue::ScalarI32(x) => Some(f64::from(*x)),
        FieldValue::ScalarU16(x) => Some(f64::from(*x)),
        FieldValue::ScalarU8(x) => Some(f64::from(*x)),
        _ => None,
    }
}

/// Reads a PX4 ULog into a [`Flight`] (see the crate documentation): poses from
/// `vehicle_local_position` (NED) with `vehicle_attitude`'s quaternion slerped onto them,
/// rotor speeds from `esc_status` (the first four `esc[].esc_rpm`, rows of fewer ESCs
/// dropped). Times are the log's, µs since boot.
pub fn read_ulog(path: &Path) -> Result<(Flight, LogSummary), FlightLogError> {
    let (mut s, mut summary) = streams(path)?;
    let missing = |topic, what| FlightLogError::MissingTopic { path: path.to_owned(), topic, what };
    if s.positions.samples.is_empty() {
        return Err(missing(POSITION, "the position"));
    }
    if s.attitudes.samples.is_empty() {
        return Err(missing(ATTITUDE, "the attitude"));
    }
    if s.rpm.samples.is_empty() {
        return Err(missing(ESC, "the rotor speeds (esc_rpm of four ESCs), the model's control input"));
    }
    summary.out_of_order = s.positions.out_of_order + s.attitudes.out_of_order + s.rpm.out_of_order;
    summary.repeated = s.positions.ordered() + s.attitudes.ordered() + s.rpm.ordered();
    summary.positions = s.positions.samples.len();
    summary.attitudes = s.attitudes.samples.len();
    summary.rotor_speeds = s.rpm.samples.len();
    let flight = assemble(path, &s.positions.samples, &s.attitudes.samples, &s.rpm.samples, &mut summary);
    Ok((flight, summary))
}

/// The three streams of a ULog, as logged.
#[derive(Debug, Default)]
pub(crate) struct Streams {
    pub(crate) positions: Stream<[f64; 3]>,
    pub(crate) attitudes: Stream<[f64; 4]>,
    pub(crate) rpm: Stream<[f32; 4]>,
}

pub(crate) fn streams(path: &Path) -> Result<(Streams, LogSummary), FlightLogError> {
    let io = |source| FlightLogError::Io { path: path.to_owned(), source };
    let file = std::fs::File::open(path).map_err(io)?;
    if !file.metadata().map_err(io)?.is_file() {
        return Err(io(std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a regular file")));
    }
    let ulog = |source| FlightLogError::Ulog { path: path.to_owned(), source };
    let parser = ULogParserBuilder::new(BufReader::new(file))
        .set_subscription_allow_list([POSITION, ATTITUDE, ESC])
        .build()
        .map_err(ulog)?;
    let (mut positions, mut attitudes, mut rpm) = (Stream::default(), Stream::default(), Stream::default());
    let mut summary = LogSummary::default();
    for message in parser {
        let UlogMessage::LoggedData(d) = message.map_err(ulog)? else { continue };
        summary.records += 1;
        let f = &d.data;
        // Multi-instance topics (a second estimator, a second ESC bus): the first instance.
        if f.multi_id_index.is_some_and(|i| i > 0) {
            continue;
        }
        let t_us = d.timestamp as i64;
        match &*f.name {
            POSITION => {
                let p = ["x", "y", "z"].map(|k| field(f, k).and_then(scalar).unwrap_or(f64::NAN));
                if p.iter().all(|v| v.is_finite()) {
                    positions.push(t_us, p);
                } else {
                    summary.non_finite += 1;
                }
            }
            ATTITUDE => match field(f, "q") {
                Some(FieldValue::ArrayF32(q)) if q.len() == 4 && q.iter().all(|v| v.is_finite()) => {
                    let q = [0, 1, 2, 3].map(|i| f64::from(q[i]));
                    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
                    if norm > 0.5 {
                        attitudes.push(t_us, q.map(|c| c / norm));
                    } else {
                        summary.non_finite += 1;
                    }
                }
                _ => summary.non_finite += 1,
            },
            ESC => {
                let Some(FieldValue::ArrayOther(escs)) = field(f, "esc") else { continue };
                let speeds: Vec<f32> = escs
                    .iter()
                    .take(4)
                    .filter_map(|e| field(e, "esc_rpm").and_then(scalar))
                    .map(|r| r as f32)
                    .collect();
                if let [a, b, c, d] = speeds[..] {
                    rpm.push(t_us, [a, b, c, d]);
                }
            }
            _ => {}
        }
    }
    Ok((Streams { positions, attitudes, rpm }, summary))
}
