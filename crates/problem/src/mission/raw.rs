//! The mission file as written: every value a semantic check may reject is `Spanned`, so
//! that the check can report its line; and the errors of the YAML reader, with their line
//! and field path.

use super::MissionError;
use crate::settings::{ConstraintEncoding, RiskEstimate, RiskMethod, SafetyConstraints, SafetyDirection, SafetyForm};
use serde::de::{self, value::MapAccessDeserializer, Deserializer, MapAccess, Visitor};
use serde::Deserialize;
use serde_path_to_error::Segment;
use serde_saphyr::{ExternalMessageSource, MessageFormatter, Spanned, UserMessageFormatter};
use std::fmt;
use std::path::PathBuf;

/// `Some` when the key is present, from its value, which may not be `null`: with serde's
/// own `Option`, `key: null` would silently take the default, as a misspelt key would
/// without `deny_unknown_fields`.
fn present<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<Option<T>, D::Error> {
    match Option::<T>::deserialize(d)? {
        Some(v) => Ok(Some(v)),
        None => Err(de::Error::custom("`null` is not a value here; leave the key out to take its default")),
    }
}

/// As [`present`], for a section or list that has a default: the default only when absent.
fn present_or_default<'de, D: Deserializer<'de>, T: Deserialize<'de>>(d: D) -> Result<T, D::Error> {
    present(d).map(|v| v.expect("present returns a value or an error"))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawMission {
    pub(super) name: Spanned<String>,
    pub(super) model: RawModel,
    pub(super) start: RawStart,
    pub(super) goal: RawGoal,
    pub(super) horizon: Spanned<usize>,
    pub(super) risk_bound: Spanned<f64>,
    #[serde(default, deserialize_with = "present_or_default")]
    pub(super) obstacles: Vec<Spanned<RawObstacle>>,
    pub(super) bounds: RawBounds,
    #[serde(default, deserialize_with = "present_or_default")]
    pub(super) cost: RawCost,
    #[serde(default, deserialize_with = "present_or_default")]
    pub(super) planner: RawPlanner,
}

/// `model`, tagged by its first key `kind`. Serde's own internally tagged enums buffer the
/// mapping and so lose every location inside it; reading `kind` first and handing the rest
/// of the mapping straight to the variant keeps them.
pub(super) enum RawModel {
    Dubins(RawDubins),
    Learned(RawLearned),
}

const MODEL_KINDS: &str = "dubins, learned";

impl<'de> Deserialize<'de> for RawModel {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ModelVisitor;

        impl<'de> Visitor<'de> for ModelVisitor {
            type Value = RawModel;

            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a mapping whose first key is `kind` (one of: {MODEL_KINDS})")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<RawModel, A::Error> {
                if map.next_key::<String>()?.as_deref() != Some("kind") {
                    return Err(de::Error::custom(format!(
                        "the first key of `model` must be `kind` (one of: {MODEL_KINDS})"
                    )));
                }
                let kind: String = map.next_value()?;
                let rest = MapAccessDeserializer::new(map);
                match kind.as_str() {
                    "dubins" => RawDubins::deserialize(rest).map(RawModel::Dubins),
                    "learned" => RawLearned::deserialize(rest).map(RawModel::Learned),
                    other => {
                        Err(de::Error::custom(format!("unknown model kind `{other}` (known kinds: {MODEL_KINDS})")))
                    }
                }
            }
        }

        deserializer.deserialize_map(ModelVisitor)
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawDubins {
    pub(super) dt: Spanned<f64>,
    pub(super) noise: RawDubinsNoise,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLearned {
    pub(super) path: Spanned<PathBuf>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawDubinsNoise {
    pub(super) v: Spanned<(f64, f64)>,
    pub(super) theta: Spanned<(f64, f64)>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStart {
    pub(super) mean: Spanned<Vec<f64>>,
    pub(super) uniform_halfwidth: Spanned<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawGoal {
    #[serde(rename = "box")]
    pub(super) bbox: Spanned<RawBox>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawBox {
    pub(super) min: Spanned<Vec<f64>>,
    pub(super) max: Spanned<Vec<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawBounds {
    pub(super) state: RawBox,
    pub(super) control: RawBox,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawObstacle {
    #[serde(default, deserialize_with = "present")]
    pub(super) name: Option<String>,
    pub(super) center: Spanned<Vec<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) semi_axes: Option<Spanned<Vec<f64>>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) angle_deg: Option<Spanned<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) rotation_deg: Option<Spanned<Vec<f64>>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) matrix: Option<Spanned<Vec<Vec<f64>>>>,
}

#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCost {
    #[serde(default, deserialize_with = "present")]
    pub(super) control_weights: Option<Spanned<Vec<f64>>>,
}

#[derive(Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPlanner {
    #[serde(default, deserialize_with = "present")]
    pub(super) samples: Option<Spanned<usize>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) screening_samples: Option<Spanned<usize>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) beta0: Option<Spanned<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) beta_growth: Option<Spanned<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) max_iterations: Option<Spanned<usize>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) refine: Option<bool>,
    #[serde(default, deserialize_with = "present")]
    pub(super) refine_iterations: Option<Spanned<usize>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) refine_min_gain: Option<Spanned<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) margin_fallback: Option<bool>,
    #[serde(default, deserialize_with = "present")]
    pub(super) seed: Option<u64>,
    #[serde(default, deserialize_with = "present")]
    pub(super) risk_method: Option<Spanned<RiskMethod>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) safety_direction: Option<SafetyDirection>,
    #[serde(default, deserialize_with = "present")]
    pub(super) risk_estimate: Option<RiskEstimate>,
    #[serde(default, deserialize_with = "present")]
    pub(super) mc_samples: Option<Spanned<usize>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) constraint_encoding: Option<Spanned<ConstraintEncoding>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) safety_constraints: Option<SafetyConstraints>,
    #[serde(default, deserialize_with = "present")]
    pub(super) safety_form: Option<SafetyForm>,
    #[serde(default, deserialize_with = "present")]
    pub(super) routes: Option<Spanned<usize>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) route_clearance: Option<Spanned<f64>>,
    #[serde(default, deserialize_with = "present")]
    pub(super) stopping_tail: Option<Spanned<usize>>,
}

/// A syntax or type error from the YAML reader, with the path `serde_path_to_error`
/// recorded up to it (none when the error came after the document was read).
pub(super) fn yaml_error(
    origin: &str,
    err: &serde_saphyr::Error,
    path: Option<&serde_path_to_error::Path>,
) -> MissionError {
    let err = err.without_snippet();
    // `Spanned` reads its content through a field named `value`, and a key not yet read
    // shows as `?`; neither is a key of the file (no key of the format is called `value`).
    // An unknown key is the last segment of its own path and is named again below.
    let mut segments: Vec<&Segment> = path.map(|p| p.iter().collect()).unwrap_or_default();
    if matches!(err, serde_saphyr::Error::SerdeUnknownField { .. }) {
        segments.pop();
    }
    let mut field = String::new();
    for segment in segments {
        match segment {
            Segment::Seq { index } => field.push_str(&format!("[{index}]")),
            Segment::Map { key } if key != "value" => push_key(&mut field, key),
            Segment::Enum { variant } => push_key(&mut field, variant),
            Segment::Map { .. } | Segment::Unknown => {}
        }
    }
    let message = match err {
        serde_saphyr::Error::SerdeUnknownField { field: key, expected, .. } => {
            push_key(&mut field, key);
            let allowed: Vec<String> = expected.iter().map(|k| format!("`{k}`")).collect();
            format!("unknown key; the keys allowed here are {}", allowed.join(", "))
        }
        serde_saphyr::Error::SerdeMissingField { field: key, .. } => {
            let parent = if field.is_empty() { "the top level".to_string() } else { format!("`{field}`") };
            push_key(&mut field, key);
            format!("required key missing from {parent}")
        }
        serde_saphyr::Error::ExternalMessage { source, msg, .. }
            if matches!(**source, ExternalMessageSource::Parser(_)) =>
        {
            format!("YAML syntax error: {}", msg.replace(char::is_control, " "))
        }
        serde_saphyr::Error::InvalidScalar { ty, .. } => match *ty {
            "floating point" => "expected a number".to_string(),
            ty if ty.starts_with('u') => "expected a whole number >= 0".to_string(),
            ty => format!("expected a value of type {ty}"),
        },
        other => {
            let text = UserMessageFormatter.format_message(other).replace(char::is_control, " ");
            if field.is_empty() {
                format!("{text}; a mission file is a mapping with keys such as `name:` and `model:`")
            } else {
                text
            }
        }
    };
    MissionError::Invalid { origin: origin.to_string(), line: err.location().map_or(1, |l| l.line()), field, message }
}

fn push_key(field: &mut String, key: &str) {
    if !field.is_empty() {
        field.push('.');
    }
    field.push_str(key);
}
