//! NoMaD's `traj_data.pkl`: a Python pickle of `{"position": ndarray (T, 2), "yaw": ndarray (T,)}`
//! of float64, written by hand because no crate writes numpy arrays as pickles. Protocol 3, the
//! way `pickle.dumps` writes numpy arrays: `numpy.core.multiarray._reconstruct` with the array's
//! state (version, shape, dtype, Fortran order, raw bytes). numpy 2 still loads that name.

const PROTO: u8 = 0x80;
const GLOBAL: u8 = b'c';
const MARK: u8 = b'(';
const TUPLE: u8 = b't';
const TUPLE1: u8 = 0x85;
const TUPLE2: u8 = 0x86;
const TUPLE3: u8 = 0x87;
const REDUCE: u8 = b'R';
const BUILD: u8 = b'b';
const BININT: u8 = b'J';
const NONE: u8 = b'N';
const NEWTRUE: u8 = 0x88;
const NEWFALSE: u8 = 0x89;
const SHORT_BINBYTES: u8 = b'C';
const BINBYTES: u8 = b'B';
const SHORT_BINUNICODE: u8 = 0x8c;
const EMPTY_DICT: u8 = b'}';
const SETITEM: u8 = b's';
const STOP: u8 = b'.';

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

/// The bytes of `traj_data.pkl`.
pub fn traj_data(positions: &[[f64; 2]], yaws: &[f64]) -> Vec<u8> {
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
