//! NoMaD's `traj_data.pkl`: a Python pickle of `{"position": ndarray (T, 2), "yaw": ndarray (T,)}`,
//! what the authors' dataset scripts write beside each trajectory's numbered frames.
//!
//! Read and written here by hand. The pickle crates resolve only Python's builtin globals:
//! `serde-pickle` has no way to rebuild numpy's `_reconstruct` (or protocol 5's `_frombuffer`)
//! with its state, so the arrays' raw bytes cannot be reached through it, and no crate writes
//! numpy arrays as pickles. The reader runs the opcodes that `pickle.dump` of a dict of numpy
//! arrays (or of lists of floats) emits, protocols 2–5, and refuses any other with its code.
//! The writer uses protocol 3, the way `pickle.dumps` writes numpy arrays:
//! `numpy.core.multiarray._reconstruct` with the array's state (version, shape, dtype, Fortran
//! order, raw bytes), a name numpy 2 still loads.

use std::collections::HashMap;
use std::path::Path;

use crate::PlannerError;

/// A trajectory's poses, one per frame (m, rad).
#[derive(Clone, Debug, PartialEq)]
pub struct TrajData {
    pub position: Vec<[f64; 2]>,
    pub yaw: Vec<f64>,
}

/// The file NoMaD's datasets keep beside each trajectory's frames.
pub const FILE: &str = "traj_data.pkl";

const PROTO: u8 = 0x80;
const FRAME: u8 = 0x95;
const STOP: u8 = b'.';
const MARK: u8 = b'(';
const EMPTY_DICT: u8 = b'}';
const EMPTY_LIST: u8 = b']';
const EMPTY_TUPLE: u8 = b')';
const DICT: u8 = b'd';
const LIST: u8 = b'l';
const TUPLE: u8 = b't';
const TUPLE1: u8 = 0x85;
const TUPLE2: u8 = 0x86;
const TUPLE3: u8 = 0x87;
const SETITEM: u8 = b's';
const SETITEMS: u8 = b'u';
const APPEND: u8 = b'a';
const APPENDS: u8 = b'e';
const GLOBAL: u8 = b'c';
const STACK_GLOBAL: u8 = 0x93;
const MEMOIZE: u8 = 0x94;
const BINPUT: u8 = b'q';
const LONG_BINPUT: u8 = b'r';
const BINGET: u8 = b'h';
const LONG_BINGET: u8 = b'j';
const BININT: u8 = b'J';
const BININT1: u8 = b'K';
const BININT2: u8 = b'M';
const LONG1: u8 = 0x8a;
const NONE: u8 = b'N';
const NEWTRUE: u8 = 0x88;
const NEWFALSE: u8 = 0x89;
const BINFLOAT: u8 = b'G';
const SHORT_BINUNICODE: u8 = 0x8c;
const BINUNICODE: u8 = b'X';
const BINUNICODE8: u8 = 0x8d;
const SHORT_BINBYTES: u8 = b'C';
const BINBYTES: u8 = b'B';
const BINBYTES8: u8 = 0x8e;
const BYTEARRAY8: u8 = 0x96;
const REDUCE: u8 = b'R';
const BUILD: u8 = b'b';
const NEWOBJ: u8 = 0x81;

/// What the opcodes build: Python's values, and calls left unevaluated (a numpy array is the
/// call of `_reconstruct` with its state, or of `_frombuffer`).
#[derive(Clone, Debug)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Text(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    Dict(Vec<(Value, Value)>),
    Global(String),
    Call { callable: Box<Value>, args: Vec<Value>, state: Option<Box<Value>> },
    Mark,
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or("truncated")?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn uint(&mut self, n: usize) -> Result<usize, String> {
        let mut le = [0u8; 8];
        le[..n].copy_from_slice(self.take(n)?);
        usize::try_from(u64::from_le_bytes(le)).map_err(|e| e.to_string())
    }

    fn line(&mut self) -> Result<String, String> {
        let rest = &self.bytes[self.at..];
        let end = rest.iter().position(|&b| b == b'\n').ok_or("truncated")?;
        let text = String::from_utf8(rest[..end].to_vec()).map_err(|e| e.to_string())?;
        self.at += end + 1;
        Ok(text)
    }

    fn text(&mut self, n: usize) -> Result<Value, String> {
        Ok(Value::Text(String::from_utf8(self.take(n)?.to_vec()).map_err(|e| e.to_string())?))
    }
}

/// The values since the last mark, which is dropped.
fn pop_mark(stack: &mut Vec<Value>) -> Result<Vec<Value>, String> {
    let mark = stack.iter().rposition(|v| matches!(v, Value::Mark)).ok_or("no mark")?;
    let items = stack.split_off(mark + 1);
    stack.pop();
    Ok(items)
}

fn pop(stack: &mut Vec<Value>) -> Result<Value, String> {
    stack.pop().ok_or_else(|| "stack underflow".to_string())
}

fn pairs(items: Vec<Value>) -> Result<Vec<(Value, Value)>, String> {
    if !items.len().is_multiple_of(2) {
        return Err("odd number of dict items".into());
    }
    let mut out = Vec::with_capacity(items.len() / 2);
    let mut items = items.into_iter();
    while let (Some(k), Some(v)) = (items.next(), items.next()) {
        out.push((k, v));
    }
    Ok(out)
}

fn unpickle(bytes: &[u8]) -> Result<Value, String> {
    let mut r = Reader { bytes, at: 0 };
    let mut stack: Vec<Value> = Vec::new();
    let mut memo: HashMap<usize, Value> = HashMap::new();
    loop {
        let at = r.at;
        let op = r.take(1)?[0];
        match op {
            PROTO => {
                r.take(1)?;
            }
            FRAME => {
                r.take(8)?;
            }
            STOP => return pop(&mut stack),
            MARK => stack.push(Value::Mark),
            EMPTY_DICT => stack.push(Value::Dict(Vec::new())),
            EMPTY_LIST => stack.push(Value::List(Vec::new())),
            EMPTY_TUPLE => stack.push(Value::Tuple(Vec::new())),
            DICT => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::Dict(pairs(items)?));
            }
            LIST => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::List(items));
            }
            TUPLE => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::Tuple(items));
            }
            TUPLE1 | TUPLE2 | TUPLE3 => {
                let n = usize::from(op - TUPLE1 + 1);
                let items = stack.split_off(stack.len().checked_sub(n).ok_or("stack underflow")?);
                stack.push(Value::Tuple(items));
            }
            SETITEM | SETITEMS => {
                let items = if op == SETITEM {
                    let v = pop(&mut stack)?;
                    vec![pop(&mut stack)?, v]
                } else {
                    pop_mark(&mut stack)?
                };
                match stack.last_mut() {
                    Some(Value::Dict(d)) => d.extend(pairs(items)?),
                    _ => return Err("items set on something not a dict".into()),
                }
            }
            APPEND | APPENDS => {
                let items = if op == APPEND { vec![pop(&mut stack)?] } else { pop_mark(&mut stack)? };
                match stack.last_mut() {
                    Some(Value::List(l)) => l.extend(items),
                    _ => return Err("items appended to something not a list".into()),
                }
            }
            GLOBAL => {
                let (module, name) = (r.line()?, r.line()?);
                stack.push(Value::Global(format!("{module}.{name}")));
            }
            STACK_GLOBAL => {
                let (name, module) = (pop(&mut stack)?, pop(&mut stack)?);
                match (module, name) {
                    (Value::Text(m), Value::Text(n)) => stack.push(Value::Global(format!("{m}.{n}"))),
                    _ => return Err("a global named by something not text".into()),
                }
            }
            MEMOIZE | BINPUT | LONG_BINPUT => {
                let key = match op {
                    MEMOIZE => memo.len(),
                    BINPUT => r.uint(1)?,
                    _ => r.uint(4)?,
                };
                memo.insert(key, stack.last().ok_or("stack underflow")?.clone());
            }
            BINGET | LONG_BINGET => {
                let key = r.uint(if op == BINGET { 1 } else { 4 })?;
                stack.push(memo.get(&key).ok_or("a memo key never put")?.clone());
            }
            BININT => stack.push(Value::Int(i64::from(i32::from_le_bytes(r.take(4)?.try_into().expect("4 bytes"))))),
            BININT1 => stack.push(Value::Int(r.uint(1)? as i64)),
            BININT2 => stack.push(Value::Int(r.uint(2)? as i64)),
            LONG1 => {
                let n = r.uint(1)?;
                let digits = r.take(n)?;
                if n > 8 {
                    return Err("an integer wider than 64 bits".into());
                }
                // Little-endian two's complement, sign-extended.
                let fill = if digits.last().is_some_and(|&b| b & 0x80 != 0) { 0xff } else { 0 };
                let mut le = [fill; 8];
                le[..n].copy_from_slice(digits);
                stack.push(Value::Int(i64::from_le_bytes(le)));
            }
            NONE => stack.push(Value::None),
            NEWTRUE => stack.push(Value::Bool(true)),
            NEWFALSE => stack.push(Value::Bool(false)),
            BINFLOAT => stack.push(Value::Float(f64::from_be_bytes(r.take(8)?.try_into().expect("8 bytes")))),
            SHORT_BINUNICODE | BINUNICODE | BINUNICODE8 => {
                let n = r.uint(match op {
                    SHORT_BINUNICODE => 1,
                    BINUNICODE => 4,
                    _ => 8,
                })?;
                let text = r.text(n)?;
                stack.push(text);
            }
            SHORT_BINBYTES | BINBYTES | BINBYTES8 | BYTEARRAY8 => {
                let n = r.uint(match op {
                    SHORT_BINBYTES => 1,
                    BINBYTES => 4,
                    _ => 8,
                })?;
                stack.push(Value::Bytes(r.take(n)?.to_vec()));
            }
            REDUCE | NEWOBJ => {
                let args = match pop(&mut stack)? {
                    Value::Tuple(args) => args,
                    _ => return Err("a call's arguments are not a tuple".into()),
                };
                let callable = Box::new(pop(&mut stack)?);
                stack.push(Value::Call { callable, args, state: None });
            }
            BUILD => {
                let new_state = pop(&mut stack)?;
                match stack.last_mut() {
                    Some(Value::Call { state, .. }) => *state = Some(Box::new(new_state)),
                    _ => return Err("state given to something not an object".into()),
                }
            }
            other => return Err(format!("unsupported pickle opcode 0x{other:02x} at byte {at}")),
        }
    }
}

fn global_named(v: &Value, name: &str) -> bool {
    matches!(v, Value::Global(g) if g.rsplit('.').next() == Some(name))
}

/// A numpy dtype (`dtype("f8" | "f4", …)` with its byte order in the state): the element's
/// width in bytes and whether it is big-endian.
fn float_dtype(dtype: &Value) -> Result<(usize, bool), String> {
    let Value::Call { callable, args, state } = dtype else { return Err("an array's dtype is not a dtype".into()) };
    if !global_named(callable, "dtype") {
        return Err("an array's dtype is not a dtype".into());
    }
    let big = matches!(state.as_deref(), Some(Value::Tuple(s)) if matches!(s.get(1), Some(Value::Text(o)) if o == ">"));
    match args.first() {
        Some(Value::Text(code)) if code == "f8" => Ok((8, big)),
        Some(Value::Text(code)) if code == "f4" => Ok((4, big)),
        Some(Value::Text(code)) => Err(format!("arrays of '{code}' (float64 or float32 only)")),
        _ => Err("an array's dtype has no type code".into()),
    }
}

fn decode(raw: &[u8], (width, big): (usize, bool)) -> Result<Vec<f64>, String> {
    if !raw.len().is_multiple_of(width) {
        return Err("an array's bytes are not whole elements".into());
    }
    Ok(raw
        .chunks_exact(width)
        .map(|b| match (width, big) {
            (8, false) => f64::from_le_bytes(b.try_into().expect("8 bytes")),
            (8, true) => f64::from_be_bytes(b.try_into().expect("8 bytes")),
            (_, false) => f64::from(f32::from_le_bytes(b.try_into().expect("4 bytes"))),
            (_, true) => f64::from(f32::from_be_bytes(b.try_into().expect("4 bytes"))),
        })
        .collect())
}

/// Raw bytes: a bytes object, or what protocol 2 writes for one (`_codecs.encode(text,
/// "latin1")`, each character a byte).
fn bytes_of(v: &Value) -> Result<Vec<u8>, String> {
    match v {
        Value::Bytes(raw) => Ok(raw.clone()),
        Value::Call { callable, args, .. } if global_named(callable, "encode") => match args.as_slice() {
            [Value::Text(text), Value::Text(codec)] if codec == "latin1" => {
                text.chars().map(|c| u8::try_from(u32::from(c)).map_err(|e| e.to_string())).collect()
            }
            _ => Err("bytes encoded other than as latin-1".into()),
        },
        _ => Err("an array's data is not bytes".into()),
    }
}

fn shape_of(v: &Value) -> Result<Vec<usize>, String> {
    match v {
        Value::Tuple(dims) => dims
            .iter()
            .map(|d| match d {
                Value::Int(n) => usize::try_from(*n).map_err(|e| e.to_string()),
                _ => Err("an array's shape is not integers".into()),
            })
            .collect(),
        _ => Err("an array's shape is not a tuple".into()),
    }
}

/// An array's shape and values in C order: a numpy array (`_reconstruct` with its state, or
/// protocol 5's `_frombuffer`) or nested lists of numbers.
fn array(v: &Value) -> Result<(Vec<usize>, Vec<f64>), String> {
    match v {
        Value::Call { callable, state: Some(state), .. } if global_named(callable, "_reconstruct") => {
            let Value::Tuple(state) = state.as_ref() else { return Err("an array's state is not a tuple".into()) };
            let (shape, dtype, fortran, raw) = match state.as_slice() {
                [_, shape, dtype, Value::Bool(fortran), raw] => (shape, dtype, fortran, bytes_of(raw)?),
                _ => return Err("an array's state is not (version, shape, dtype, order, bytes)".into()),
            };
            let shape = shape_of(shape)?;
            let values = decode(&raw, float_dtype(dtype)?)?;
            Ok((shape.clone(), if *fortran { to_c_order(&shape, &values) } else { values }))
        }
        Value::Call { callable, args, .. } if global_named(callable, "_frombuffer") => {
            let [Value::Bytes(raw), dtype, shape, Value::Text(order)] = args.as_slice() else {
                return Err("an array's buffer is not (bytes, dtype, shape, order)".into());
            };
            let shape = shape_of(shape)?;
            let values = decode(raw, float_dtype(dtype)?)?;
            Ok((shape.clone(), if order == "F" { to_c_order(&shape, &values) } else { values }))
        }
        Value::List(items) => {
            let mut values = Vec::new();
            let mut inner: Option<Vec<usize>> = None;
            for item in items {
                match item {
                    Value::Float(x) => values.push(*x),
                    Value::Int(n) => values.push(*n as f64),
                    nested => {
                        let (shape, mut v) = array(nested)?;
                        if inner.get_or_insert_with(|| shape.clone()) != &shape {
                            return Err("a ragged list".into());
                        }
                        values.append(&mut v);
                    }
                }
            }
            let mut shape = vec![items.len()];
            shape.extend(inner.unwrap_or_default());
            if shape.iter().product::<usize>() != values.len() {
                return Err("a list mixing numbers and lists".into());
            }
            Ok((shape, values))
        }
        _ => Err("not an array".into()),
    }
}

/// A 2-d array stored column by column, row by row (higher ranks are refused later).
fn to_c_order(shape: &[usize], values: &[f64]) -> Vec<f64> {
    match shape {
        [rows, cols] => (0..rows * cols).map(|k| values[(k % cols) * rows + k / cols]).collect(),
        _ => values.to_vec(),
    }
}

/// Parses the bytes of a `traj_data.pkl`.
pub fn parse(bytes: &[u8]) -> Result<TrajData, String> {
    let Value::Dict(items) = unpickle(bytes)? else { return Err("not a dict".into()) };
    let field = |name: &str| {
        items
            .iter()
            .find(|(k, _)| matches!(k, Value::Text(t) if t == name))
            .map(|(_, v)| array(v).map_err(|e| format!("{name}: {e}")))
            .unwrap_or_else(|| Err(format!("no '{name}'")))
    };
    let (position_shape, positions) = field("position")?;
    let (yaw_shape, yaw) = field("yaw")?;
    let frames = match position_shape.as_slice() {
        [n, 2] => *n,
        other => return Err(format!("position has shape {other:?}, not (frames, 2)")),
    };
    if !matches!(yaw_shape.as_slice(), [n] | [n, 1] if *n == frames) {
        return Err(format!("yaw has shape {yaw_shape:?}, not ({frames},) as the positions"));
    }
    Ok(TrajData { position: positions.chunks_exact(2).map(|p| [p[0], p[1]]).collect(), yaw })
}

/// Reads `path`, a `traj_data.pkl`.
pub fn read(path: &Path) -> Result<TrajData, PlannerError> {
    let bytes = std::fs::read(path).map_err(|e| PlannerError::Data(format!("{}: {e}", path.display())))?;
    parse(&bytes).map_err(|e| PlannerError::Data(format!("{}: {e}", path.display())))
}

struct Writer(Vec<u8>);

impl Writer {
    fn global(&mut self, module: &str, name: &str) {
        self.0.push(GLOBAL);
        self.0.extend_from_slice(format!("{module}\n{name}\n").as_bytes());
    }

    fn int(&mut self, v: i32) {
        self.0.push(BININT);
        self.0.extend_from_slice(&v.to_le_bytes());
    }

    fn text(&mut self, s: &str) {
        self.0.push(SHORT_BINUNICODE);
        self.0.push(s.len() as u8);
        self.0.extend_from_slice(s.as_bytes());
    }

    fn ndarray(&mut self, shape: &[usize], values: &[f64]) {
        self.global("numpy.core.multiarray", "_reconstruct");
        self.global("numpy", "ndarray");
        self.int(0);
        self.0.push(TUPLE1);
        self.0.extend_from_slice(&[SHORT_BINBYTES, 1, b'b']);
        self.0.push(TUPLE3);
        self.0.push(REDUCE);
        // State: (1, shape, dtype('<f8'), False, raw bytes).
        self.0.push(MARK);
        self.int(1);
        for &d in shape {
            self.int(d as i32);
        }
        self.0.push(match shape.len() {
            1 => TUPLE1,
            2 => TUPLE2,
            _ => unreachable!("1-d and 2-d arrays only"),
        });
        self.global("numpy", "dtype");
        self.text("f8");
        self.0.extend_from_slice(&[NEWFALSE, NEWTRUE, TUPLE3, REDUCE]);
        self.0.push(MARK);
        self.int(3);
        self.text("<");
        self.0.extend_from_slice(&[NONE, NONE, NONE]);
        self.int(-1);
        self.int(-1);
        self.int(0);
        self.0.extend_from_slice(&[TUPLE, BUILD]);
        self.0.push(NEWFALSE);
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.0.push(BINBYTES);
        self.0.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
        self.0.extend_from_slice(&bytes);
        self.0.extend_from_slice(&[TUPLE, BUILD]);
    }
}

/// The bytes of a `traj_data.pkl` of `positions` and `yaws`.
pub fn to_pickle(positions: &[[f64; 2]], yaws: &[f64]) -> Vec<u8> {
    let mut w = Writer(vec![PROTO, 3, EMPTY_DICT]);
    w.text("position");
    let flat: Vec<f64> = positions.iter().flatten().copied().collect();
    w.ndarray(&[positions.len(), 2], &flat);
    w.0.push(SETITEM);
    w.text("yaw");
    w.ndarray(&[yaws.len()], yaws);
    w.0.push(SETITEM);
    w.0.push(STOP);
    w.0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> Vec<u8> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/traj_data").join(name);
        std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    #[test]
    fn what_it_writes_it_reads() {
        let positions = [[1.5, -2.0], [1.625, -2.0], [1.75, -1.875]];
        let yaws = [0.25, 0.5, -3.0];
        let bytes = to_pickle(&positions, &yaws);
        // Checked with Python: pickle.load gives the same arrays of float64 (numpy 2.4).
        assert_eq!(&bytes[..3], &[PROTO, 3, EMPTY_DICT]);
        assert!(String::from_utf8_lossy(&bytes).contains("numpy.core.multiarray\n_reconstruct\n"));
        assert_eq!(parse(&bytes).unwrap(), TrajData { position: positions.to_vec(), yaw: yaws.to_vec() });
    }

    /// Written by Python 3.11's `pickle.dump` with numpy 2.4 (tests/fixtures/traj_data/README.md):
    /// the same trajectory at each protocol NoMaD's scripts may have used, float32 yaws, Fortran
    /// order, and plain lists.
    #[test]
    fn it_reads_what_python_writes() {
        let expected = TrajData { position: vec![[0.0, 0.5], [0.125, 0.5], [0.25, 0.625]], yaw: vec![0.0, 0.25, -1.5] };
        for name in ["protocol2.pkl", "protocol4.pkl", "protocol5.pkl", "float32_fortran.pkl", "lists.pkl"] {
            assert_eq!(parse(&fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}")), expected, "{name}");
        }
    }

    #[test]
    fn malformed_files_are_refused_with_a_reason() {
        let cut = to_pickle(&[[1.0, 2.0]], &[0.5]);
        assert_eq!(parse(&cut[..cut.len() - 9]).unwrap_err(), "truncated");
        assert_eq!(parse(&fixture("wrong_shape.pkl")).unwrap_err(), "position has shape [3, 3], not (frames, 2)");
        assert_eq!(parse(&fixture("yaw_mismatch.pkl")).unwrap_err(), "yaw has shape [2], not (3,) as the positions");
        assert!(parse(b"\x80\x04\xff").unwrap_err().starts_with("unsupported pickle opcode 0xff"));
        assert_eq!(parse(&[PROTO, 2, EMPTY_LIST, STOP]).unwrap_err(), "not a dict");
    }
}
