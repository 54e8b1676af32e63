//! Decodes a CDR payload with nothing but its `ros2msg` schema text, as a tool that knows no FALCON type would
//! (Foxglove, rosbag2): the definition and its `MSG:` dependencies are parsed into field lists and the bytes are
//! walked by the CDR rules, giving JSON. `falcon inspect --decode` prints channels with it, and the tests use it
//! to check that every recorded channel is what its schema says.

use std::collections::HashMap;

use serde_json::{Map, Number, Value};

/// A parsed schema: the top-level type and every type it uses, by `pkg/Type`.
#[derive(Debug, Clone)]
pub struct Ros2Schema {
    root: String,
    types: HashMap<String, Vec<Field>>,
}

#[derive(Debug, Clone)]
struct Field {
    name: String,
    ty: FieldType,
    arity: Arity,
}

#[derive(Debug, Clone, PartialEq)]
enum FieldType {
    Primitive(Primitive),
    String { max: Option<usize> },
    Nested(String),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Primitive {
    Bool,
    Byte,
    Char,
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Arity {
    One,
    Fixed(usize),
    Sequence { max: Option<usize> },
}

fn primitive(name: &str) -> Option<Primitive> {
    use Primitive::*;
    Some(match name {
        "bool" => Bool,
        "byte" => Byte,
        "char" => Char,
        "int8" => I8,
        "uint8" => U8,
        "int16" => I16,
        "uint16" => U16,
        "int32" => I32,
        "uint32" => U32,
        "int64" => I64,
        "uint64" => U64,
        "float32" => F32,
        "float64" => F64,
        _ => return None,
    })
}

impl Primitive {
    fn size(self) -> usize {
        use Primitive::*;
        match self {
            Bool | Byte | Char | I8 | U8 => 1,
            I16 | U16 => 2,
            I32 | U32 | F32 => 4,
            I64 | U64 | F64 => 8,
        }
    }
}

/// `pkg/msg/Type` or `pkg/Type` as `pkg/Type`.
fn short_name(name: &str) -> String {
    name.replacen("/msg/", "/", 1)
}

impl Ros2Schema {
    /// Parses a schema of type `name` (`pkg/msg/Type`); every type it names must be defined in `text`.
    pub fn parse(name: &str, text: &str) -> Result<Self, String> {
        let root = short_name(name);
        let mut types = HashMap::new();
        let mut current = root.clone();
        let mut lines: Vec<&str> = Vec::new();
        let flush = |ty: &str, lines: &mut Vec<&str>, types: &mut HashMap<String, Vec<Field>>| {
            let package = ty.split('/').next().unwrap_or_default().to_string();
            let fields = lines.iter().filter_map(|l| parse_field(l, &package).transpose()).collect::<Result<_, _>>();
            lines.clear();
            fields.map(|f| types.insert(ty.to_string(), f))
        };
        for line in text.lines() {
            if line.starts_with("====") {
                continue;
            }
            if let Some(dep) = line.strip_prefix("MSG: ") {
                flush(&current, &mut lines, &mut types)?;
                current = short_name(dep.trim());
                continue;
            }
            lines.push(line);
        }
        flush(&current, &mut lines, &mut types)?;
        let schema = Self { root, types };
        schema.check(&schema.root, 0)?;
        Ok(schema)
    }

    /// Every nested type is defined, and nesting is finite.
    fn check(&self, ty: &str, depth: usize) -> Result<(), String> {
        if depth > 32 {
            return Err(format!("{ty}: types nest more than 32 deep"));
        }
        let fields = self.types.get(ty).ok_or_else(|| format!("type {ty} is used but not defined in the schema"))?;
        for f in fields {
            if let FieldType::Nested(inner) = &f.ty {
                self.check(inner, depth + 1)?;
            }
        }
        Ok(())
    }

    /// The field names of the top-level type, in order.
    pub fn field_names(&self) -> Vec<String> {
        self.types[&self.root].iter().map(|f| f.name.clone()).collect()
    }

    /// Decodes a whole CDR payload (encapsulation header first) to JSON; the payload must end with the message
    /// (up to 3 bytes of padding).
    pub fn decode(&self, payload: &[u8]) -> Result<Value, String> {
        let (header, body) = payload.split_at_checked(4).ok_or("shorter than the encapsulation header")?;
        let little = match header[..2] {
            [0x00, 0x01] => true,
            [0x00, 0x00] => false,
            _ => return Err(format!("encapsulation {:02x}{:02x} is not plain CDR", header[0], header[1])),
        };
        let mut cursor = Cursor { body, at: 0, little };
        let value = self.decode_type(&self.root, &mut cursor)?;
        match body.len() - cursor.at {
            0..=3 => Ok(value),
            extra => Err(format!("{extra} bytes left after the message")),
        }
    }

    fn decode_type(&self, ty: &str, c: &mut Cursor) -> Result<Value, String> {
        let mut object = Map::new();
        for f in &self.types[ty] {
            let value = match f.arity {
                Arity::One => self.decode_one(&f.ty, c),
                Arity::Fixed(n) => self.decode_many(&f.ty, n, c),
                Arity::Sequence { max } => {
                    let n = c.u32()? as usize;
                    if max.is_some_and(|m| n > m) {
                        return Err(format!("`{}` holds {n} elements, its bound is {}", f.name, max.unwrap()));
                    }
                    self.decode_many(&f.ty, n, c)
                }
            }
            .map_err(|e| format!("{}.{}: {e}", ty, f.name))?;
            object.insert(f.name.clone(), value);
        }
        Ok(Value::Object(object))
    }

    fn decode_many(&self, ty: &FieldType, n: usize, c: &mut Cursor) -> Result<Value, String> {
        // Every element takes at least one byte: a count beyond what is left is corrupt, not a reason to allocate.
        if n > c.remaining() {
            return Err(format!("{n} elements claimed, {} bytes left", c.remaining()));
        }
        (0..n).map(|_| self.decode_one(ty, c)).collect::<Result<Vec<_>, _>>().map(Value::Array)
    }

    fn decode_one(&self, ty: &FieldType, c: &mut Cursor) -> Result<Value, String> {
        match ty {
            FieldType::Primitive(p) => c.primitive(*p),
            FieldType::String { max } => {
                let s = c.string()?;
                if max.is_some_and(|m| s.len() > m) {
                    return Err(format!("string of {} bytes, its bound is {}", s.len(), max.unwrap()));
                }
                Ok(Value::String(s))
            }
            FieldType::Nested(inner) => self.decode_type(inner, c),
        }
    }
}

/// One line of a definition: a field, or None for comments, blank lines and constants.
fn parse_field(line: &str, package: &str) -> Result<Option<Field>, String> {
    let line = line.split('#').next().unwrap_or_default().trim();
    if line.is_empty() {
        return Ok(None);
    }
    let mut parts = line.split_whitespace();
    let (Some(ty), Some(name)) = (parts.next(), parts.next()) else {
        return Err(format!("`{line}`: expected a type and a name"));
    };
    if name.contains('=') || parts.clone().next().is_some_and(|p| p.starts_with('=')) {
        return Ok(None); // a constant: `uint8 NAME=1`
    }
    let (base, arity) = match ty.split_once('[') {
        None => (ty, Arity::One),
        Some((base, rest)) => {
            let inside = rest.strip_suffix(']').ok_or_else(|| format!("`{ty}`: unclosed array bracket"))?;
            let arity = if inside.is_empty() {
                Arity::Sequence { max: None }
            } else if let Some(bound) = inside.strip_prefix("<=") {
                Arity::Sequence { max: Some(bound.parse().map_err(|_| format!("`{ty}`: bad bound"))?) }
            } else {
                Arity::Fixed(inside.parse().map_err(|_| format!("`{ty}`: bad array length"))?)
            };
            (base, arity)
        }
    };
    let ty = if let Some(p) = primitive(base) {
        FieldType::Primitive(p)
    } else if base == "string" || base.starts_with("string<=") {
        let max = base.strip_prefix("string<=").map(|b| b.parse().map_err(|_| format!("`{base}`: bad bound")));
        FieldType::String { max: max.transpose()? }
    } else if base == "Header" {
        FieldType::Nested("std_msgs/Header".to_string())
    } else if base.contains('/') {
        FieldType::Nested(short_name(base))
    } else {
        FieldType::Nested(format!("{package}/{base}"))
    };
    Ok(Some(Field { name: name.to_string(), ty, arity }))
}

/// Reads CDR primitives aligned to their size, relative to the first byte after the encapsulation header.
struct Cursor<'a> {
    body: &'a [u8],
    at: usize,
    little: bool,
}

impl Cursor<'_> {
    fn remaining(&self) -> usize {
        self.body.len() - self.at
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&[u8], String> {
        let start = self.at.div_ceil(align) * align;
        let end = start.checked_add(n).filter(|&e| e <= self.body.len());
        let end =
            end.ok_or_else(|| format!("needs {n} bytes at offset {start}, the payload ends at {}", self.body.len()))?;
        self.at = end;
        Ok(&self.body[start..end])
    }

    fn u32(&mut self) -> Result<u32, String> {
        let b: [u8; 4] = self.take(4, 4)?.try_into().expect("4 bytes");
        Ok(if self.little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) })
    }

    fn string(&mut self) -> Result<String, String> {
        let len = self.u32()? as usize;
        let bytes = self.take(len, 1)?;
        let text = match bytes.split_last() {
            Some((0, text)) => text,
            Some(_) => return Err("string without its NUL terminator".to_string()),
            None => return Err("string of length 0 (no room for its NUL terminator)".to_string()),
        };
        String::from_utf8(text.to_vec()).map_err(|_| "string is not UTF-8".to_string())
    }

    fn primitive(&mut self, p: Primitive) -> Result<Value, String> {
        let little = self.little;
        let bytes = self.take(p.size(), p.size())?;
        macro_rules! num {
            ($t:ty) => {{
                let b = bytes.try_into().expect("sized");
                if little {
                    <$t>::from_le_bytes(b)
                } else {
                    <$t>::from_be_bytes(b)
                }
            }};
        }
        use Primitive::*;
        Ok(match p {
            Bool => match bytes[0] {
                0 => Value::Bool(false),
                1 => Value::Bool(true),
                b => return Err(format!("bool byte {b}")),
            },
            Byte | Char | U8 => Value::from(bytes[0]),
            I8 => Value::from(bytes[0] as i8),
            I16 => Value::from(num!(i16)),
            U16 => Value::from(num!(u16)),
            I32 => Value::from(num!(i32)),
            U32 => Value::from(num!(u32)),
            I64 => Value::from(num!(i64)),
            U64 => Value::from(num!(u64)),
            F32 => float(num!(f32) as f64),
            F64 => float(num!(f64)),
        })
    }
}

/// JSON has no NaN or infinity: those become strings.
fn float(v: f64) -> Value {
    Number::from_f64(v).map(Value::Number).unwrap_or_else(|| Value::String(v.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const POSE: &str = "geometry_msgs/Pose pose\nuint8[<=2] small\nstring[] names\n\
================================================================================\n\
MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n\
================================================================================\n\
MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n\
================================================================================\n\
MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

    fn payload() -> Vec<u8> {
        let mut b = vec![0, 1, 0, 0];
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&1u32.to_le_bytes());
        b.push(7);
        b.extend_from_slice(&[0, 0, 0]); // pad to 4
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&3u32.to_le_bytes());
        b.extend_from_slice(b"ab\0");
        b
    }

    #[test]
    fn a_hand_built_payload_decodes_field_by_field() {
        let schema = Ros2Schema::parse("falcon_test/msg/T", POSE).unwrap();
        let v = schema.decode(&payload()).unwrap();
        assert_eq!(v["pose"]["position"]["z"], 3.0);
        assert_eq!(v["pose"]["orientation"]["w"], 1.0);
        assert_eq!(v["small"], serde_json::json!([7]));
        assert_eq!(v["names"], serde_json::json!(["ab"]));
    }

    #[test]
    fn corrupt_payloads_and_schemas_are_refused_with_the_reason() {
        let schema = Ros2Schema::parse("falcon_test/msg/T", POSE).unwrap();
        let mut bad = payload();
        bad.truncate(bad.len() - 2);
        assert!(schema.decode(&bad).unwrap_err().contains("names"));
        let mut over = payload();
        over[4 + 56] = 3; // `small` claims 3 elements, bound 2
        assert!(schema.decode(&over).unwrap_err().contains("bound"));
        let mut huge = payload();
        huge[4 + 64..4 + 68].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(schema.decode(&huge).unwrap_err().contains("claimed"));
        assert!(Ros2Schema::parse("p/msg/T", "Missing m\n").unwrap_err().contains("p/Missing"));
    }
}
