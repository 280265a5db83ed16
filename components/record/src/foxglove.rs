//! The two Foxglove message schemas the 3D panel draws natively, in their
//! JSON form (schema encoding `jsonschema`, message encoding `json`):
//! `foxglove.FrameTransforms` and `foxglove.SceneUpdate`.
//!
//! Field names, nesting and enum values follow Foxglove's published message
//! schemas (docs.foxglove.dev, "Message schemas"): times are
//! `{sec, nsec}`, enums are integers (`LinePrimitive.type`: 0 line strip),
//! every array field of a `SceneEntity` is present (empty when unused), so a
//! message valid against the schemas below is valid against Foxglove's own.
//! The schemas are written here for the primitives dtp draws (cubes,
//! spheres, cylinders, lines); the other primitive arrays are declared as
//! arrays and always sent empty.

use serde::Serialize;
use serde_json::{json, Value};

/// Schema name of the frame transforms channel.
pub const FRAME_TRANSFORMS: &str = "foxglove.FrameTransforms";
/// Schema name of the scene channel.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";

/// `time`: seconds and nanoseconds since the epoch of the timeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    pub fn from_nanos(ns: u64) -> Time {
        Time {
            sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `duration`; zero = forever.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
pub struct Duration {
    pub sec: i32,
    pub nsec: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl From<[f64; 3]> for Vector3 {
    fn from(v: [f64; 3]) -> Self {
        Vector3 {
            x: v[0],
            y: v[1],
            z: v[2],
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl Color {
    pub const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
        Color { r, g, b, a }
    }
}

/// `foxglove.FrameTransform`: the child frame's pose in the parent frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameTransform {
    pub timestamp: Time,
    pub parent_frame_id: String,
    pub child_frame_id: String,
    pub translation: Vector3,
    pub rotation: Quaternion,
}

#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct FrameTransforms {
    pub transforms: Vec<FrameTransform>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CubePrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub color: Color,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpherePrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub color: Color,
}

/// A cylinder along its local z axis; `size` is (diameter x, diameter y,
/// height z); `bottom_scale`/`top_scale` 1 for a straight cylinder.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CylinderPrimitive {
    pub pose: Pose,
    pub size: Vector3,
    pub bottom_scale: f64,
    pub top_scale: f64,
    pub color: Color,
}

/// `LinePrimitive.type`: 0 = line strip.
pub const LINE_STRIP: i32 = 0;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LinePrimitive {
    #[serde(rename = "type")]
    pub kind: i32,
    pub pose: Pose,
    /// Width in pixels when `scale_invariant`, else in metres.
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Vector3>,
    pub color: Color,
    /// Per-point colors (empty: `color` for all).
    pub colors: Vec<Color>,
    /// Point indices (empty: all points in order).
    pub indices: Vec<u32>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

/// `foxglove.SceneEntity`. The primitive arrays dtp does not draw are
/// always empty (`Vec<Value>` only so the field exists).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    pub id: String,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub arrows: Vec<Value>,
    pub cubes: Vec<CubePrimitive>,
    pub spheres: Vec<SpherePrimitive>,
    pub cylinders: Vec<CylinderPrimitive>,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Vec<Value>,
    pub texts: Vec<Value>,
    pub models: Vec<Value>,
}

impl SceneEntity {
    /// An empty entity `id` in `frame_id` at `timestamp`, kept until
    /// replaced.
    pub fn new(timestamp: Time, frame_id: &str, id: &str) -> SceneEntity {
        SceneEntity {
            timestamp,
            frame_id: frame_id.to_string(),
            id: id.to_string(),
            lifetime: Duration::default(),
            frame_locked: false,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneEntityDeletion {
    pub timestamp: Time,
    /// 0 = the entity with `id`, 1 = all.
    #[serde(rename = "type")]
    pub kind: i32,
    pub id: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct SceneUpdate {
    pub deletions: Vec<SceneEntityDeletion>,
    pub entities: Vec<SceneEntity>,
}

// ------------------------------------------------------------------ schemas

fn object(title: &str, props: Value, required: &[&str]) -> Value {
    json!({"title": title, "type": "object", "properties": props, "required": required})
}

fn time_schema() -> Value {
    json!({"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        "required": ["sec", "nsec"]})
}

fn duration_schema() -> Value {
    json!({"type": "object", "title": "duration", "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
        "required": ["sec", "nsec"]})
}

fn numbers(title: &str, names: &[&str]) -> Value {
    let mut props = serde_json::Map::new();
    for n in names {
        props.insert((*n).into(), json!({"type": "number"}));
    }
    object(title, Value::Object(props), names)
}

fn vector3() -> Value {
    numbers("foxglove.Vector3", &["x", "y", "z"])
}

fn quaternion() -> Value {
    numbers("foxglove.Quaternion", &["x", "y", "z", "w"])
}

fn color() -> Value {
    numbers("foxglove.Color", &["r", "g", "b", "a"])
}

fn pose() -> Value {
    object(
        "foxglove.Pose",
        json!({"position": vector3(), "orientation": quaternion()}),
        &["position", "orientation"],
    )
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

/// JSON Schema of `foxglove.FrameTransforms`.
pub fn frame_transforms_schema() -> Value {
    let tf = object(
        "foxglove.FrameTransform",
        json!({
            "timestamp": time_schema(),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": vector3(),
            "rotation": quaternion(),
        }),
        &[
            "timestamp",
            "parent_frame_id",
            "child_frame_id",
            "translation",
            "rotation",
        ],
    );
    object(
        FRAME_TRANSFORMS,
        json!({"transforms": array(tf)}),
        &["transforms"],
    )
}

/// JSON Schema of `foxglove.SceneUpdate` (cubes, spheres, cylinders and
/// lines described in full; the other primitive arrays as arrays).
pub fn scene_update_schema() -> Value {
    let cube = object(
        "foxglove.CubePrimitive",
        json!({"pose": pose(), "size": vector3(), "color": color()}),
        &["pose", "size", "color"],
    );
    let sphere = object(
        "foxglove.SpherePrimitive",
        json!({"pose": pose(), "size": vector3(), "color": color()}),
        &["pose", "size", "color"],
    );
    let cylinder = object(
        "foxglove.CylinderPrimitive",
        json!({"pose": pose(), "size": vector3(), "bottom_scale": {"type": "number"},
               "top_scale": {"type": "number"}, "color": color()}),
        &["pose", "size", "bottom_scale", "top_scale", "color"],
    );
    let line = object(
        "foxglove.LinePrimitive",
        json!({
            "type": {"title": "foxglove.LineType", "enum": [0, 1, 2]},
            "pose": pose(),
            "thickness": {"type": "number"},
            "scale_invariant": {"type": "boolean"},
            "points": array(vector3()),
            "color": color(),
            "colors": array(color()),
            "indices": array(json!({"type": "integer", "minimum": 0})),
        }),
        &[
            "type",
            "pose",
            "thickness",
            "scale_invariant",
            "points",
            "color",
            "colors",
            "indices",
        ],
    );
    let kv = object(
        "foxglove.KeyValuePair",
        json!({"key": {"type": "string"}, "value": {"type": "string"}}),
        &["key", "value"],
    );
    let any_object = json!({"type": "object"});
    let entity = object(
        "foxglove.SceneEntity",
        json!({
            "timestamp": time_schema(),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": duration_schema(),
            "frame_locked": {"type": "boolean"},
            "metadata": array(kv),
            "arrows": array(any_object.clone()),
            "cubes": array(cube),
            "spheres": array(sphere),
            "cylinders": array(cylinder),
            "lines": array(line),
            "triangles": array(any_object.clone()),
            "texts": array(any_object.clone()),
            "models": array(any_object),
        }),
        &[
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ],
    );
    let deletion = object(
        "foxglove.SceneEntityDeletion",
        json!({"timestamp": time_schema(),
               "type": {"title": "foxglove.SceneEntityDeletionType", "enum": [0, 1]},
               "id": {"type": "string"}}),
        &["timestamp", "type", "id"],
    );
    object(
        SCENE_UPDATE,
        json!({"deletions": array(deletion), "entities": array(entity)}),
        &["deletions", "entities"],
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// Every field the schema requires is in the serialised message and no
    /// other (checked recursively on the shapes dtp sends).
    fn matches(schema: &Value, v: &Value, path: &str) {
        match schema.get("type").and_then(Value::as_str) {
            Some("object") => {
                let o = v
                    .as_object()
                    .unwrap_or_else(|| panic!("{path}: not an object"));
                let props = schema["properties"].as_object();
                if let Some(props) = props {
                    for k in o.keys() {
                        assert!(props.contains_key(k), "{path}.{k}: not in the schema");
                    }
                    for r in schema["required"].as_array().unwrap() {
                        let r = r.as_str().unwrap();
                        assert!(o.contains_key(r), "{path}.{r}: missing");
                        matches(&props[r], &o[r], &format!("{path}.{r}"));
                    }
                }
            }
            Some("array") => {
                for (i, x) in v.as_array().unwrap().iter().enumerate() {
                    matches(&schema["items"], x, &format!("{path}[{i}]"));
                }
            }
            Some("number") => assert!(v.is_number(), "{path}"),
            Some("integer") => assert!(v.is_u64() || v.is_i64(), "{path}"),
            Some("string") => assert!(v.is_string(), "{path}"),
            Some("boolean") => assert!(v.is_boolean(), "{path}"),
            _ => {}
        }
    }

    #[test]
    fn messages_have_the_schema_fields() {
        let t = Time::from_nanos(1_500_000_001);
        assert_eq!(
            t,
            Time {
                sec: 1,
                nsec: 500_000_001
            }
        );
        let tf = FrameTransforms {
            transforms: vec![FrameTransform {
                timestamp: t,
                parent_frame_id: "base_link".into(),
                child_frame_id: "shoulder_link".into(),
                translation: [0.0, 0.0, 0.16].into(),
                rotation: Quaternion::default(),
            }],
        };
        matches(
            &frame_transforms_schema(),
            &serde_json::to_value(&tf).unwrap(),
            "",
        );
        let mut e = SceneEntity::new(t, "base_link", "arm");
        e.cubes.push(CubePrimitive {
            pose: Pose::default(),
            size: [0.1; 3].into(),
            color: Color::rgba(1.0, 1.0, 1.0, 1.0),
        });
        e.lines.push(LinePrimitive {
            kind: LINE_STRIP,
            pose: Pose::default(),
            thickness: 2.0,
            scale_invariant: true,
            points: vec![[0.0; 3].into(), [1.0, 0.0, 0.0].into()],
            color: Color::rgba(1.0, 0.0, 0.0, 1.0),
            colors: vec![],
            indices: vec![],
        });
        let su = SceneUpdate {
            deletions: vec![],
            entities: vec![e],
        };
        let v = serde_json::to_value(&su).unwrap();
        assert_eq!(v["entities"][0]["lines"][0]["type"], json!(0));
        matches(&scene_update_schema(), &v, "");
    }
}
