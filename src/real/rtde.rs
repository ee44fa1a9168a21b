//! The RTDE wire format (Universal Robots' Real-Time Data Exchange, protocol version 2):
//! packages are `uint16 size (header included) + uint8 type + payload`, big-endian. This module
//! is the codec only: package types, the variable types and their sizes, encoding, and a
//! decoder that turns any byte stream into packages or errors, never a panic.

use std::fmt;

pub const PORT: u16 = 30004;
pub const PROTOCOL_VERSION: u16 = 2;
/// A package larger than this is refused (the controller's own limit is 4 KiB).
pub const MAX_PACKAGE: usize = 4096;

/// Package types (ASCII letters on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    RequestProtocolVersion = b'V',
    GetUrcontrolVersion = b'v',
    TextMessage = b'M',
    DataPackage = b'U',
    SetupOutputs = b'O',
    SetupInputs = b'I',
    Start = b'S',
    Pause = b'P',
}

impl Kind {
    pub fn from_byte(b: u8) -> Option<Kind> {
        use Kind::*;
        [RequestProtocolVersion, GetUrcontrolVersion, TextMessage, DataPackage, SetupOutputs, SetupInputs, Start, Pause].into_iter().find(|k| *k as u8 == b)
    }
}

/// The first `N` bytes of `b` (callers check the length first).
pub fn be_bytes<const N: usize>(b: &[u8]) -> [u8; N] {
    let mut a = [0u8; N];
    a.copy_from_slice(&b[..N]);
    a
}

/// The RTDE variable types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VarType {
    Bool,
    Uint8,
    Uint32,
    Uint64,
    Int32,
    Double,
    Vector3d,
    Vector6d,
    Vector6Int32,
    Vector6Uint32,
}

impl VarType {
    pub const ALL: [VarType; 10] = [VarType::Bool, VarType::Uint8, VarType::Uint32, VarType::Uint64, VarType::Int32, VarType::Double, VarType::Vector3d, VarType::Vector6d, VarType::Vector6Int32, VarType::Vector6Uint32];

    pub fn name(self) -> &'static str {
        match self {
            VarType::Bool => "BOOL",
            VarType::Uint8 => "UINT8",
            VarType::Uint32 => "UINT32",
            VarType::Uint64 => "UINT64",
            VarType::Int32 => "INT32",
            VarType::Double => "DOUBLE",
            VarType::Vector3d => "VECTOR3D",
            VarType::Vector6d => "VECTOR6D",
            VarType::Vector6Int32 => "VECTOR6INT32",
            VarType::Vector6Uint32 => "VECTOR6UINT32",
        }
    }

    pub fn parse(s: &str) -> Option<VarType> {
        VarType::ALL.into_iter().find(|t| t.name() == s)
    }

    pub fn size(self) -> usize {
        match self {
            VarType::Bool | VarType::Uint8 => 1,
            VarType::Uint32 | VarType::Int32 => 4,
            VarType::Uint64 | VarType::Double => 8,
            VarType::Vector3d => 24,
            VarType::Vector6d => 48,
            VarType::Vector6Int32 | VarType::Vector6Uint32 => 24,
        }
    }
}

/// A value of one RTDE variable.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    pub fn var_type(&self) -> VarType {
        match self {
            Value::Bool(_) => VarType::Bool,
            Value::Uint8(_) => VarType::Uint8,
            Value::Uint32(_) => VarType::Uint32,
            Value::Uint64(_) => VarType::Uint64,
            Value::Int32(_) => VarType::Int32,
            Value::Double(_) => VarType::Double,
            Value::Vector3d(_) => VarType::Vector3d,
            Value::Vector6d(_) => VarType::Vector6d,
            Value::Vector6Int32(_) => VarType::Vector6Int32,
            Value::Vector6Uint32(_) => VarType::Vector6Uint32,
        }
    }

    /// A zero of the type (the emulator's default for variables it does not simulate).
    pub fn zero(t: VarType) -> Value {
        match t {
            VarType::Bool => Value::Bool(false),
            VarType::Uint8 => Value::Uint8(0),
            VarType::Uint32 => Value::Uint32(0),
            VarType::Uint64 => Value::Uint64(0),
            VarType::Int32 => Value::Int32(0),
            VarType::Double => Value::Double(0.0),
            VarType::Vector3d => Value::Vector3d([0.0; 3]),
            VarType::Vector6d => Value::Vector6d([0.0; 6]),
            VarType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            VarType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    pub fn encode(&self, out: &mut Vec<u8>) {
        match self {
            Value::Bool(b) => out.push(*b as u8),
            Value::Uint8(v) => out.push(*v),
            Value::Uint32(v) => out.extend(v.to_be_bytes()),
            Value::Uint64(v) => out.extend(v.to_be_bytes()),
            Value::Int32(v) => out.extend(v.to_be_bytes()),
            Value::Double(v) => out.extend(v.to_be_bytes()),
            Value::Vector3d(v) => v.iter().for_each(|x| out.extend(x.to_be_bytes())),
            Value::Vector6d(v) => v.iter().for_each(|x| out.extend(x.to_be_bytes())),
            Value::Vector6Int32(v) => v.iter().for_each(|x| out.extend(x.to_be_bytes())),
            Value::Vector6Uint32(v) => v.iter().for_each(|x| out.extend(x.to_be_bytes())),
        }
    }

    /// Decodes a value of type `t` from the front of `b` (which must hold `t.size()` bytes).
    pub fn decode(t: VarType, b: &[u8]) -> Result<Value, DecodeError> {
        if b.len() < t.size() {
            return Err(DecodeError::Truncated { needed: t.size(), got: b.len() });
        }
        let f = |i: usize| f64::from_be_bytes(be_bytes(&b[8 * i..]));
        let u = |i: usize| u32::from_be_bytes(be_bytes(&b[4 * i..]));
        Ok(match t {
            VarType::Bool => Value::Bool(b[0] != 0),
            VarType::Uint8 => Value::Uint8(b[0]),
            VarType::Uint32 => Value::Uint32(u(0)),
            VarType::Uint64 => Value::Uint64(u64::from_be_bytes(be_bytes(b))),
            VarType::Int32 => Value::Int32(u(0) as i32),
            VarType::Double => Value::Double(f(0)),
            VarType::Vector3d => Value::Vector3d(std::array::from_fn(f)),
            VarType::Vector6d => Value::Vector6d(std::array::from_fn(f)),
            VarType::Vector6Int32 => Value::Vector6Int32(std::array::from_fn(|i| u(i) as i32)),
            VarType::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(u)),
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum DecodeError {
    Truncated { needed: usize, got: usize },
    BadSize(usize),
    UnknownKind(u8),
    WrongRecipe { expected: u8, got: u8 },
    Malformed(String),
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Truncated { needed, got } => write!(f, "truncated package: needs {needed} bytes, has {got}"),
            DecodeError::BadSize(n) => write!(f, "package size {n} is outside 3..={MAX_PACKAGE}"),
            DecodeError::UnknownKind(k) => write!(f, "unknown package type {k} ({:?})", *k as char),
            DecodeError::WrongRecipe { expected, got } => write!(f, "data package for recipe {got}, expected {expected}"),
            DecodeError::Malformed(m) => write!(f, "malformed package: {m}"),
        }
    }
}

impl std::error::Error for DecodeError {}

/// One package: its type and payload (header stripped).
#[derive(Debug, Clone, PartialEq)]
pub struct Package {
    pub kind: Kind,
    pub payload: Vec<u8>,
}

impl Package {
    pub fn new(kind: Kind, payload: Vec<u8>) -> Self {
        Package { kind, payload }
    }

    pub fn encode(&self) -> Vec<u8> {
        let n = 3 + self.payload.len();
        let mut out = Vec::with_capacity(n);
        out.extend((n as u16).to_be_bytes());
        out.push(self.kind as u8);
        out.extend(&self.payload);
        out
    }
}

/// Splits a byte stream into packages. `feed` bytes as they arrive; `next` yields complete
/// packages, `Ok(None)` when more bytes are needed, or an error for a package that cannot be
/// valid (after which the stream is out of sync and the connection should be dropped).
#[derive(Debug, Default)]
pub struct Decoder {
    buf: Vec<u8>,
}

impl Decoder {
    pub fn feed(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    pub fn next(&mut self) -> Result<Option<Package>, DecodeError> {
        if self.buf.len() < 3 {
            return Ok(None);
        }
        let size = u16::from_be_bytes([self.buf[0], self.buf[1]]) as usize;
        if !(3..=MAX_PACKAGE).contains(&size) {
            return Err(DecodeError::BadSize(size));
        }
        let kind = Kind::from_byte(self.buf[2]).ok_or(DecodeError::UnknownKind(self.buf[2]))?;
        if self.buf.len() < size {
            return Ok(None);
        }
        let payload = self.buf[3..size].to_vec();
        self.buf.drain(..size);
        Ok(Some(Package { kind, payload }))
    }
}

/// A recipe: the variables of a data package, in order, with their types.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    pub id: u8,
    pub names: Vec<String>,
    pub types: Vec<VarType>,
}

impl Recipe {
    pub fn encode(&self, values: &[Value]) -> Result<Package, DecodeError> {
        if values.len() != self.types.len() {
            return Err(DecodeError::Malformed(format!("recipe {} has {} variables, got {} values", self.id, self.types.len(), values.len())));
        }
        let mut p = vec![self.id];
        for (v, (t, n)) in values.iter().zip(self.types.iter().zip(&self.names)) {
            if v.var_type() != *t {
                return Err(DecodeError::Malformed(format!("{n} is {}, got a {}", t.name(), v.var_type().name())));
            }
            v.encode(&mut p);
        }
        Ok(Package::new(Kind::DataPackage, p))
    }

    /// Decodes a `U` package of this recipe.
    pub fn decode(&self, payload: &[u8]) -> Result<Vec<Value>, DecodeError> {
        let (&id, mut rest) = payload.split_first().ok_or(DecodeError::Truncated { needed: 1, got: 0 })?;
        if id != self.id {
            return Err(DecodeError::WrongRecipe { expected: self.id, got: id });
        }
        let need: usize = self.types.iter().map(|t| t.size()).sum();
        if rest.len() != need {
            return Err(DecodeError::Malformed(format!("recipe {} needs {need} data bytes, package has {}", self.id, rest.len())));
        }
        let mut out = Vec::with_capacity(self.types.len());
        for t in &self.types {
            out.push(Value::decode(*t, rest)?);
            rest = &rest[t.size()..];
        }
        Ok(out)
    }
}

/// `NOT_FOUND` / `IN_USE` answers name the variable; other types parse.
pub fn parse_types(names: &[String], answer: &str) -> Result<Vec<VarType>, String> {
    let parts: Vec<&str> = answer.split(',').collect();
    if parts.len() != names.len() {
        return Err(format!("asked for {} variables, the controller answered {} types ({answer})", names.len(), parts.len()));
    }
    parts
        .iter()
        .zip(names)
        .map(|(t, n)| match *t {
            "NOT_FOUND" => Err(format!("variable '{n}' is not known to the controller (NOT_FOUND)")),
            "IN_USE" => Err(format!("input variable '{n}' is already in use by another client (IN_USE)")),
            t => VarType::parse(t).ok_or_else(|| format!("variable '{n}' has unknown type '{t}'")),
        })
        .collect()
}

/// Everything a byte stream can reach in the decoding path, for the fuzz target
/// (`fuzz/fuzz_targets/rtde_decoder.rs`) and its seeded stand-in in the tests: the first byte
/// picks how the stream is cut into reads, the next bytes a recipe of types, the rest is fed
/// to a `Decoder`; every package is decoded with the recipe, and every answer string parsed.
/// It must return (errors are fine) and never panic.
pub fn fuzz_decode(data: &[u8]) {
    let Some((&cut, rest)) = data.split_first() else { return };
    let ntypes = (rest.first().copied().unwrap_or(0) % 8) as usize;
    let types: Vec<VarType> = rest.iter().skip(1).take(ntypes).map(|b| VarType::ALL[*b as usize % VarType::ALL.len()]).collect();
    let names: Vec<String> = (0..types.len()).map(|i| format!("v{i}")).collect();
    let recipe = Recipe { id: rest.get(1).copied().unwrap_or(1), names: names.clone(), types };
    let stream = rest.get(1 + ntypes..).unwrap_or(&[]);
    let mut dec = Decoder::default();
    let step = (cut as usize % 17) + 1;
    for chunk in stream.chunks(step) {
        dec.feed(chunk);
        loop {
            match dec.next() {
                Ok(Some(p)) => {
                    let _ = recipe.decode(&p.payload);
                    let _ = parse_types(&names, &String::from_utf8_lossy(p.payload.get(1..).unwrap_or(&[])));
                }
                Ok(None) => break,
                // A broken stream stays broken: the client drops the connection.
                Err(_) => return,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: VarType) -> Value {
        match t {
            VarType::Bool => Value::Bool(true),
            VarType::Uint8 => Value::Uint8(201),
            VarType::Uint32 => Value::Uint32(0xDEAD_BEEF),
            VarType::Uint64 => Value::Uint64(0x0123_4567_89AB_CDEF),
            VarType::Int32 => Value::Int32(-123_456),
            VarType::Double => Value::Double(-1.25e-3),
            VarType::Vector3d => Value::Vector3d([0.1, -0.2, 0.3]),
            VarType::Vector6d => Value::Vector6d([1.0, -2.0, 3.5, -4.25, 5e-9, f64::MAX]),
            VarType::Vector6Int32 => Value::Vector6Int32([i32::MIN, -1, 0, 1, 2, i32::MAX]),
            VarType::Vector6Uint32 => Value::Vector6Uint32([0, 1, 2, 3, 4, u32::MAX]),
        }
    }

    #[test]
    fn random_streams_never_panic_the_decoder() {
        // The fuzz target's function on seeded random streams, with valid packages mixed in.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for i in 0..20_000 {
            let n = rng.random_range(0..200);
            let mut d: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            if i % 3 == 0 {
                let p = Package::new(Kind::DataPackage, (0..rng.random_range(0..60)).map(|_| rng.random()).collect()).encode();
                let at = rng.random_range(0..=d.len());
                d.splice(at..at, p);
            }
            fuzz_decode(&d);
        }
    }

    #[test]
    fn every_type_round_trips_big_endian_with_its_size() {
        let recipe = Recipe { id: 3, names: VarType::ALL.iter().map(|t| t.name().to_lowercase()).collect(), types: VarType::ALL.to_vec() };
        let values: Vec<Value> = VarType::ALL.iter().map(|&t| sample(t)).collect();
        let pkg = recipe.encode(&values).unwrap();
        let bytes = pkg.encode();
        let total: usize = VarType::ALL.iter().map(|t| t.size()).sum();
        assert_eq!(total, 1 + 1 + 4 + 8 + 4 + 8 + 24 + 48 + 24 + 24);
        assert_eq!(u16::from_be_bytes([bytes[0], bytes[1]]) as usize, 3 + 1 + total);
        assert_eq!(bytes[2], b'U');
        // UINT32 0xDEADBEEF starts after header, recipe id, BOOL and UINT8.
        assert_eq!(&bytes[6..10], &[0xDE, 0xAD, 0xBE, 0xEF]);
        let mut d = Decoder::default();
        d.feed(&bytes);
        let back = d.next().unwrap().unwrap();
        assert_eq!(recipe.decode(&back.payload).unwrap(), values);
        assert_eq!(d.next().unwrap(), None);
        for t in VarType::ALL {
            assert_eq!(VarType::parse(t.name()), Some(t));
        }
    }

    #[test]
    fn the_decoder_survives_any_byte_stream() {
        // Byte at a time: nothing until the package is complete.
        let p = Package::new(Kind::TextMessage, b"\x02hi".to_vec()).encode();
        let mut d = Decoder::default();
        for (i, b) in p.iter().enumerate() {
            d.feed(&[*b]);
            let r = d.next().unwrap();
            assert_eq!(r.is_some(), i + 1 == p.len());
        }
        assert!(matches!({ let mut d = Decoder::default(); d.feed(&[0, 2, b'U']); d.next() }, Err(DecodeError::BadSize(2))));
        assert!(matches!({ let mut d = Decoder::default(); d.feed(&[0xFF, 0xFF, b'U']); d.next() }, Err(DecodeError::BadSize(65535))));
        assert!(matches!({ let mut d = Decoder::default(); d.feed(&[0, 3, b'z']); d.next() }, Err(DecodeError::UnknownKind(b'z'))));
        let r = Recipe { id: 1, names: vec!["actual_q".into()], types: vec![VarType::Vector6d] };
        assert!(matches!(r.decode(&[2; 49]), Err(DecodeError::WrongRecipe { expected: 1, got: 2 })));
        assert!(matches!(r.decode(&[1; 20]), Err(DecodeError::Malformed(_))));
        assert!(r.decode(&[]).is_err());
        // Pseudo-random garbage: errors or packages, never a panic.
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        for _ in 0..2000 {
            let mut d = Decoder::default();
            let bytes: Vec<u8> = (0..64).map(|_| { x ^= x << 13; x ^= x >> 7; x ^= x << 17; x as u8 }).collect();
            d.feed(&bytes);
            while let Ok(Some(p)) = d.next() {
                let _ = r.decode(&p.payload);
            }
        }
    }

    #[test]
    fn not_found_and_in_use_name_the_variable() {
        let names: Vec<String> = vec!["actual_q".into(), "bogus".into()];
        assert!(parse_types(&names, "VECTOR6D,NOT_FOUND").unwrap_err().contains("'bogus'"));
        assert!(parse_types(&names, "IN_USE,DOUBLE").unwrap_err().contains("'actual_q'"));
        assert_eq!(parse_types(&names, "VECTOR6D,DOUBLE").unwrap(), vec![VarType::Vector6d, VarType::Double]);
        assert!(parse_types(&names, "VECTOR6D").is_err());
    }
}
