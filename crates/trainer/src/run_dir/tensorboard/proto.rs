//! The few protobuf messages of TensorBoard's `event.proto` / `summary.proto` that training logs need, encoded and
//! decoded by hand (field numbers from TensorFlow's `tensorflow/core/util/event.proto` and
//! `tensorflow/core/framework/summary.proto`).
//!
//! `Event { double wall_time = 1; int64 step = 2; oneof { string file_version = 3; Summary summary = 5; } }`,
//! `Summary { repeated Value value = 1; }`, `Value { string tag = 1; oneof { float simple_value = 2;
//! Image image = 4; } }`, `Image { int32 height = 1; int32 width = 2; int32 colorspace = 3;
//! bytes encoded_image_string = 4; }`. Zero-valued scalars are omitted, as proto3 encoders do.

/// A summary image: encoded PNG plus its size.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// 1 grey, 3 RGB, 4 RGBA.
    pub colorspace: u32,
    /// The PNG bytes.
    pub encoded: Vec<u8>,
}

/// One tagged value of a summary.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// A scalar plot point.
    Scalar {
        /// The plot's tag.
        tag: String,
        /// The value.
        value: f32,
    },
    /// An image.
    Image {
        /// The image's tag.
        tag: String,
        /// The encoded image.
        image: Image,
    },
    /// A value kind this module does not decode (histograms, tensors, …), kept by tag.
    Other {
        /// The value's tag.
        tag: String,
    },
}

impl Value {
    /// The value's tag.
    pub fn tag(&self) -> &str {
        match self {
            Value::Scalar { tag, .. } | Value::Image { tag, .. } | Value::Other { tag } => tag,
        }
    }
}

/// What an event carries.
#[derive(Clone, Debug, PartialEq)]
pub enum What {
    /// The first event of a file: `brain.Event:2`.
    FileVersion(String),
    /// Tagged values.
    Summary(Vec<Value>),
    /// Any other field (graphs, session logs…).
    Other,
}

/// One event record.
#[derive(Clone, Debug, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch.
    pub wall_time: f64,
    /// Global step.
    pub step: i64,
    /// The payload.
    pub what: What,
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, ((field as u64) << 3) | wire as u64);
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn put_uint(out: &mut Vec<u8>, field: u32, v: u64) {
    if v != 0 {
        put_key(out, field, 0);
        put_varint(out, v);
    }
}

fn encode_value(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    put_bytes(&mut out, 1, value.tag().as_bytes());
    match value {
        Value::Scalar { value, .. } => {
            put_key(&mut out, 2, 5);
            out.extend_from_slice(&value.to_le_bytes());
        }
        Value::Image { image, .. } => {
            let mut img = Vec::new();
            put_uint(&mut img, 1, image.height as u64);
            put_uint(&mut img, 2, image.width as u64);
            put_uint(&mut img, 3, image.colorspace as u64);
            put_bytes(&mut img, 4, &image.encoded);
            put_bytes(&mut out, 4, &img);
        }
        Value::Other { .. } => {}
    }
    out
}

/// Serialises an event.
pub fn encode_event(event: &Event) -> Vec<u8> {
    let mut out = Vec::new();
    if event.wall_time != 0.0 {
        put_key(&mut out, 1, 1);
        out.extend_from_slice(&event.wall_time.to_le_bytes());
    }
    put_uint(&mut out, 2, event.step as u64);
    match &event.what {
        What::FileVersion(v) => put_bytes(&mut out, 3, v.as_bytes()),
        What::Summary(values) => {
            let mut summary = Vec::new();
            for v in values {
                put_bytes(&mut summary, 1, &encode_value(v));
            }
            put_bytes(&mut out, 5, &summary);
        }
        What::Other => {}
    }
    out
}

/// A protobuf field as read: its number and raw content.
enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Bytes(&'a [u8]),
    Fixed32([u8; 4]),
}

/// An event payload that is not valid protobuf.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ProtoError {
    /// The buffer ends inside a varint.
    #[error("truncated varint")]
    TruncatedVarint,
    /// A varint of more than 10 bytes (more than 64 bits).
    #[error("varint longer than 10 bytes")]
    LongVarint,
    /// The buffer ends inside a field's value.
    #[error("truncated field")]
    TruncatedField,
    /// A wire type the decoder does not take (groups, or an unknown one).
    #[error("unsupported wire type {wire} for field {field}")]
    WireType {
        /// The wire type (the key's low 3 bits).
        wire: u64,
        /// The field number.
        field: u32,
    },
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn varint(&mut self) -> Result<u64, ProtoError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.buf.get(self.at).ok_or(ProtoError::TruncatedVarint)?;
            self.at += 1;
            v |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(ProtoError::LongVarint)
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], ProtoError> {
        let s = self.buf.get(self.at..self.at + n).ok_or(ProtoError::TruncatedField)?;
        self.at += n;
        Ok(s)
    }

    fn next(&mut self) -> Result<Option<(u32, Field<'a>)>, ProtoError> {
        if self.at >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = (key >> 3) as u32;
        let value = match key & 7 {
            0 => Field::Varint(self.varint()?),
            1 => Field::Fixed64(self.take(8)?.try_into().expect("8 bytes")),
            2 => {
                let n = self.varint()? as usize;
                Field::Bytes(self.take(n)?)
            }
            5 => Field::Fixed32(self.take(4)?.try_into().expect("4 bytes")),
            wire => return Err(ProtoError::WireType { wire, field }),
        };
        Ok(Some((field, value)))
    }
}

fn fields(buf: &[u8]) -> Reader<'_> {
    Reader { buf, at: 0 }
}

fn decode_image(buf: &[u8]) -> Result<Image, ProtoError> {
    let mut image = Image { height: 0, width: 0, colorspace: 0, encoded: Vec::new() };
    let mut r = fields(buf);
    while let Some((field, value)) = r.next()? {
        match (field, value) {
            (1, Field::Varint(v)) => image.height = v as u32,
            (2, Field::Varint(v)) => image.width = v as u32,
            (3, Field::Varint(v)) => image.colorspace = v as u32,
            (4, Field::Bytes(b)) => image.encoded = b.to_vec(),
            _ => {}
        }
    }
    Ok(image)
}

fn decode_value(buf: &[u8]) -> Result<Value, ProtoError> {
    let mut tag = String::new();
    let mut scalar = None;
    let mut image = None;
    let mut r = fields(buf);
    while let Some((field, value)) = r.next()? {
        match (field, value) {
            (1, Field::Bytes(b)) => tag = String::from_utf8_lossy(b).into_owned(),
            (2, Field::Fixed32(b)) => scalar = Some(f32::from_le_bytes(b)),
            (4, Field::Bytes(b)) => image = Some(decode_image(b)?),
            _ => {}
        }
    }
    Ok(match (scalar, image) {
        (Some(value), _) => Value::Scalar { tag, value },
        (None, Some(image)) => Value::Image { tag, image },
        (None, None) => Value::Other { tag },
    })
}

/// Parses an event payload.
pub fn decode_event(buf: &[u8]) -> Result<Event, ProtoError> {
    let mut event = Event { wall_time: 0.0, step: 0, what: What::Other };
    let mut r = fields(buf);
    while let Some((field, value)) = r.next()? {
        match (field, value) {
            (1, Field::Fixed64(b)) => event.wall_time = f64::from_le_bytes(b),
            (2, Field::Varint(v)) => event.step = v as i64,
            (3, Field::Bytes(b)) => event.what = What::FileVersion(String::from_utf8_lossy(b).into_owned()),
            (5, Field::Bytes(b)) => {
                let mut values = Vec::new();
                let mut s = fields(b);
                while let Some((field, value)) = s.next()? {
                    if let (1, Field::Bytes(v)) = (field, value) {
                        values.push(decode_value(v)?);
                    }
                }
                event.what = What::Summary(values);
            }
            _ => {}
        }
    }
    Ok(event)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_round_trip() {
        let events = [
            Event { wall_time: 1.5, step: 0, what: What::FileVersion("brain.Event:2".into()) },
            Event {
                wall_time: 2.0,
                step: 300,
                what: What::Summary(vec![Value::Scalar { tag: "a/b".into(), value: -0.25 }]),
            },
            Event {
                wall_time: 3.0,
                step: 1 << 40,
                what: What::Summary(vec![Value::Image {
                    tag: "img".into(),
                    image: Image { height: 2, width: 3, colorspace: 3, encoded: vec![1, 2, 3] },
                }]),
            },
        ];
        for e in events {
            assert_eq!(decode_event(&encode_event(&e)).unwrap(), e);
        }
    }

    #[test]
    fn scalar_encoding_matches_protobuf_bytes() {
        // What protobuf writes for Summary{value{tag:"x" simple_value:1.0}} inside an Event with step 1 (no time).
        let e =
            Event { wall_time: 0.0, step: 1, what: What::Summary(vec![Value::Scalar { tag: "x".into(), value: 1.0 }]) };
        let expect = [0x10, 0x01, 0x2a, 0x0a, 0x0a, 0x08, 0x0a, 0x01, b'x', 0x15, 0x00, 0x00, 0x80, 0x3f];
        assert_eq!(encode_event(&e), expect);
    }
}
