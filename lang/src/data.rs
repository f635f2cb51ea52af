//! Data files for `load(path)`: CSV, JSON and NumPy `.npy` arrays read into a shape and
//! row-major values, at compile time. Every failure is a message that says where in the
//! data file it is (line and field, line and column, or the header); the caller adds
//! the file name and the `.eel` location of the call. Nothing here panics on bad input.

use std::path::Path;

/// The largest data file `load` reads: 1 GiB.
pub(crate) const MAX_DATA_BYTES: u64 = 1 << 30;

/// The deepest nesting of a JSON array (the number of dimensions).
const MAX_JSON_DEPTH: usize = 32;

/// An array read from a data file.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Data {
    /// Its shape (empty for a scalar).
    pub shape: Vec<usize>,
    /// Its values in row-major (C) order.
    pub values: Vec<f64>,
}

/// Reads the data file `path`, by its extension (`.csv`, `.json` or `.npy`), with at
/// most `limit` elements.
pub(crate) fn load(path: &Path, limit: usize) -> Result<Data, String> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    let kind = match ext.as_deref() {
        Some("csv") => Kind::Csv,
        Some("json") => Kind::Json,
        Some("npy") => Kind::Npy,
        _ => {
            return Err(
                "unknown data format: the file name must end in .csv, .json or .npy".into(),
            );
        }
    };
    let bytes = crate::lower::read_bounded(path, MAX_DATA_BYTES)?;
    match kind {
        Kind::Npy => npy(&bytes, limit),
        Kind::Csv | Kind::Json => {
            let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&bytes);
            let text = std::str::from_utf8(bytes).map_err(|e| {
                format!(
                    "not UTF-8 text (invalid byte at offset {})",
                    e.valid_up_to()
                )
            })?;
            if kind == Kind::Csv {
                csv(text, limit)
            } else {
                json(text, limit)
            }
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Csv,
    Json,
    Npy,
}

fn too_many(limit: usize) -> String {
    format!("more than {limit} values, over the size limit (--max-elements)")
}

/// A finite number, or why not.
fn number(field: &str) -> Result<f64, String> {
    match field.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("`{field}` is not a finite number")),
        Err(_) if field.is_empty() => Err("an empty field".into()),
        Err(_) => Err(format!("`{field}` is not a number")),
    }
}

/// CSV: comma-separated numbers, one row per line. Blank lines and lines starting with
/// `#` are skipped; a first row with no number in it is a header and skipped too. `r`
/// rows of `c > 1` values are an `[r, c]` array, one column an `[r]` array.
pub(crate) fn csv(text: &str, limit: usize) -> Result<Data, String> {
    let mut values = Vec::new();
    let mut cols: Option<(usize, usize)> = None; // (count, line of the first row)
    let mut rows = 0usize;
    let mut header_allowed = true;
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = t.split(',').map(str::trim).collect();
        if std::mem::take(&mut header_allowed) && fields.iter().all(|f| number(f).is_err()) {
            // A header: the first row, with no number in it.
            continue;
        }
        match cols {
            None => cols = Some((fields.len(), n)),
            Some((c, first)) if c != fields.len() => {
                return Err(format!(
                    "line {n} has {} values, the first row (line {first}) has {c}: rows must all have the same length",
                    fields.len()
                ));
            }
            _ => {}
        }
        for (j, f) in fields.iter().enumerate() {
            let v = number(f).map_err(|e| format!("line {n}, field {}: {e}", j + 1))?;
            if values.len() >= limit {
                return Err(too_many(limit));
            }
            values.push(v);
        }
        rows += 1;
    }
    match cols {
        Some((c, _)) => Ok(Data {
            shape: if c == 1 { vec![rows] } else { vec![rows, c] },
            values,
        }),
        None => Err("no numbers in the file".into()),
    }
}

/// JSON: a number or nested arrays of numbers, rectangular (every array at one depth
/// has the same length, numbers only at the innermost depth).
pub(crate) fn json(text: &str, limit: usize) -> Result<Data, String> {
    let mut p = Json {
        text: text.as_bytes(),
        at: 0,
        dims: Vec::new(),
        leaf_depth: None,
        values: Vec::new(),
        limit,
    };
    p.skip_ws();
    p.value(0)?;
    p.skip_ws();
    if p.at < p.text.len() {
        return Err(p.error("unexpected text after the array"));
    }
    let depth = p.leaf_depth.unwrap_or(0);
    let shape: Option<Vec<usize>> = p.dims.iter().take(depth).copied().collect();
    match shape {
        Some(shape) => Ok(Data {
            shape,
            values: p.values,
        }),
        None => Err("no numbers in the file".into()),
    }
}

struct Json<'t> {
    text: &'t [u8],
    at: usize,
    /// The length of the arrays at each depth, once one is complete.
    dims: Vec<Option<usize>>,
    /// The depth of the numbers, once one is seen.
    leaf_depth: Option<usize>,
    values: Vec<f64>,
    limit: usize,
}

impl Json<'_> {
    /// `message` at the current position (1-based line and column).
    fn error(&self, message: &str) -> String {
        let before = &self.text[..self.at.min(self.text.len())];
        let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
        let line_start = before
            .iter()
            .rposition(|&b| b == b'\n')
            .map_or(0, |i| i + 1);
        let col = String::from_utf8_lossy(&before[line_start..])
            .chars()
            .count()
            + 1;
        format!("line {line}, column {col}: {message}")
    }

    fn skip_ws(&mut self) {
        while self.at < self.text.len()
            && matches!(self.text[self.at], b' ' | b'\t' | b'\r' | b'\n')
        {
            self.at += 1;
        }
    }

    fn value(&mut self, depth: usize) -> Result<(), String> {
        match self.text.get(self.at) {
            Some(b'[') => self.array(depth),
            Some(c) if c.is_ascii_digit() || *c == b'-' => self.number(depth),
            Some(_) => Err(self.error("expected a number or `[`")),
            None => Err(self.error("unexpected end of file")),
        }
    }

    fn array(&mut self, depth: usize) -> Result<(), String> {
        if depth >= MAX_JSON_DEPTH {
            return Err(self.error(&format!(
                "arrays nested deeper than {MAX_JSON_DEPTH} levels"
            )));
        }
        if self.leaf_depth.is_some_and(|d| depth >= d) {
            return Err(self.error("an array where the other rows have a number (ragged array)"));
        }
        let open = self.at;
        self.at += 1;
        self.skip_ws();
        let mut n = 0usize;
        if self.text.get(self.at) == Some(&b']') {
            self.at = open;
            return Err(self.error("an empty array"));
        }
        loop {
            self.value(depth + 1)?;
            n += 1;
            self.skip_ws();
            match self.text.get(self.at) {
                Some(b',') => {
                    self.at += 1;
                    self.skip_ws();
                }
                Some(b']') => {
                    self.at += 1;
                    break;
                }
                Some(_) => return Err(self.error("expected `,` or `]`")),
                None => return Err(self.error("unexpected end of file (an unclosed `[`)")),
            }
        }
        if self.dims.len() <= depth {
            self.dims.resize(depth + 1, None);
        }
        match self.dims[depth] {
            None => self.dims[depth] = Some(n),
            Some(m) if m != n => {
                self.at = open;
                return Err(self.error(&format!(
                    "an array of {n} elements where the others at this depth have {m} (ragged array)"
                )));
            }
            _ => {}
        }
        Ok(())
    }

    fn number(&mut self, depth: usize) -> Result<(), String> {
        match self.leaf_depth {
            None => self.leaf_depth = Some(depth),
            Some(d) if d != depth => {
                return Err(
                    self.error("a number where the other rows have an array (ragged array)")
                );
            }
            _ => {}
        }
        let start = self.at;
        while self.at < self.text.len()
            && matches!(
                self.text[self.at],
                b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E'
            )
        {
            self.at += 1;
        }
        let field = std::str::from_utf8(&self.text[start..self.at]).unwrap_or("");
        let v = number(field).map_err(|e| {
            self.at = start;
            self.error(&e)
        })?;
        if self.values.len() >= self.limit {
            return Err(too_many(self.limit));
        }
        self.values.push(v);
        Ok(())
    }
}

/// NumPy `.npy`: format version 1.0, 2.0 or 3.0, little-endian `float64`, `float32`,
/// `int32` or `int64`, C order.
pub(crate) fn npy(bytes: &[u8], limit: usize) -> Result<Data, String> {
    let bad = |m: &str| format!("not a valid .npy file: {m}");
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("it does not start with the magic string `\\x93NUMPY`"));
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, header_start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10usize),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => {
            return Err(format!(
                "unsupported .npy format version {major}.{minor} (1.0, 2.0 and 3.0 are read)"
            ));
        }
    };
    let data_start = header_start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("the header is longer than the file"))?;
    let header = String::from_utf8_lossy(&bytes[header_start..data_start]);
    let descr = header_value(&header, "descr")
        .and_then(|v| v.strip_prefix('\'').or_else(|| v.strip_prefix('"')))
        .and_then(|v| v.split(['\'', '"']).next())
        .ok_or_else(|| bad("no `descr` in the header"))?;
    let fortran = header_value(&header, "fortran_order")
        .ok_or_else(|| bad("no `fortran_order` in the header"))?;
    if fortran.starts_with("True") {
        return Err(
            "the array is in Fortran (column-major) order; save it in C order (numpy.ascontiguousarray)".into(),
        );
    }
    let shape_text = header_value(&header, "shape")
        .and_then(|v| v.strip_prefix('('))
        .and_then(|v| v.split(')').next())
        .ok_or_else(|| bad("no `shape` in the header"))?;
    let mut shape = Vec::new();
    for d in shape_text
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
    {
        shape.push(
            d.parse::<usize>()
                .map_err(|_| bad(&format!("the shape has `{d}`, not a size")))?,
        );
    }
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .filter(|&n| n <= limit)
        .ok_or_else(|| {
            format!(
                "the array has shape {shape:?}, more than {limit} values, over the size limit (--max-elements)"
            )
        })?;
    if count == 0 {
        return Err(format!("the array has shape {shape:?}: no values"));
    }
    let size = match descr {
        "<f8" | "<i8" => 8,
        "<f4" | "<i4" => 4,
        d if d.starts_with('>') => {
            return Err(format!(
                "the array is big-endian (`{d}`); only little-endian float64, float32, int32 and int64 are read"
            ));
        }
        d => {
            return Err(format!(
                "unsupported dtype `{d}`; only little-endian float64 (`<f8`), float32 (`<f4`), int32 (`<i4`) and int64 (`<i8`) are read"
            ));
        }
    };
    let data = &bytes[data_start..];
    if count.checked_mul(size) != Some(data.len()) {
        return Err(bad(&format!(
            "the header announces {count} values of {size} bytes, the file holds {} bytes of data",
            data.len()
        )));
    }
    let mut values = Vec::with_capacity(count);
    for c in data.chunks_exact(size) {
        let v = match descr {
            "<f8" => f64::from_le_bytes(c.try_into().unwrap_or([0; 8])),
            "<i8" => i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f64,
            "<f4" => f32::from_le_bytes(c.try_into().unwrap_or([0; 4])) as f64,
            _ => i32::from_le_bytes(c.try_into().unwrap_or([0; 4])) as f64,
        };
        if !v.is_finite() {
            return Err(format!(
                "value {} (in C order) is not finite ({v})",
                values.len()
            ));
        }
        values.push(v);
    }
    Ok(Data { shape, values })
}

/// The text after `'key':` in a `.npy` header (a Python dictionary literal).
fn header_value<'h>(header: &'h str, key: &str) -> Option<&'h str> {
    let quoted = [format!("'{key}'"), format!("\"{key}\"")];
    let at = quoted
        .iter()
        .find_map(|q| header.find(q.as_str()).map(|i| i + q.len()))?;
    let rest = header[at..].trim_start().strip_prefix(':')?;
    Some(rest.trim_start())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_shapes_and_headers() {
        let d = csv("x,y\n1,2\n3,4\n5,6\n", 100).unwrap();
        assert_eq!(
            (d.shape, d.values),
            (vec![3, 2], vec![1., 2., 3., 4., 5., 6.])
        );
        let d = csv("# a comment\n1\n\n2.5\n-3e2\n", 100).unwrap();
        assert_eq!((d.shape, d.values), (vec![3], vec![1., 2.5, -300.]));
        let d = csv("1, 2, 3\r\n", 100).unwrap();
        assert_eq!(d.shape, vec![1, 3]);
    }

    #[test]
    fn csv_errors_say_where() {
        let e = csv("1,2\n3,x\n", 100).unwrap_err();
        assert_eq!(e, "line 2, field 2: `x` is not a number");
        let e = csv("a,b\n1,2\n3\n", 100).unwrap_err();
        assert!(
            e.starts_with("line 3 has 1 values, the first row (line 2) has 2"),
            "{e}"
        );
        let e = csv("1,,2\n", 100).unwrap_err();
        assert_eq!(e, "line 1, field 2: an empty field");
        assert_eq!(csv("a,b\n", 100).unwrap_err(), "no numbers in the file");
        assert_eq!(csv("", 100).unwrap_err(), "no numbers in the file");
        assert!(
            csv("1,2,3\n", 2)
                .unwrap_err()
                .contains("more than 2 values")
        );
        assert!(
            csv("1,inf\n", 9)
                .unwrap_err()
                .contains("not a finite number")
        );
    }

    #[test]
    fn json_arrays() {
        let d = json("[[1, 2, 3], [4, 5, 6]]", 100).unwrap();
        assert_eq!(d.shape, vec![2, 3]);
        assert_eq!(d.values, vec![1., 2., 3., 4., 5., 6.]);
        assert_eq!(json(" 4.5 ", 100).unwrap().shape, Vec::<usize>::new());
        assert_eq!(json("[[[1],[2]]]", 100).unwrap().shape, vec![1, 2, 1]);
        let e = json("[[1, 2], [3]]", 100).unwrap_err();
        assert!(
            e.starts_with("line 1, column 10: an array of 1 elements"),
            "{e}"
        );
        let e = json("[[1, 2],\n 3]", 100).unwrap_err();
        assert!(e.starts_with("line 2, column 2: a number where"), "{e}");
        let e = json("[1, [2]]", 100).unwrap_err();
        assert!(e.contains("an array where"), "{e}");
        let e = json("[1, \"a\"]", 100).unwrap_err();
        assert!(e.starts_with("line 1, column 5: expected a number"), "{e}");
        assert!(json("[1, 2", 100).unwrap_err().contains("unclosed"));
        assert!(json("[]", 100).unwrap_err().contains("empty array"));
        assert!(json("[1] x", 100).unwrap_err().contains("after the array"));
        assert!(json("[1, 2, 3]", 2).unwrap_err().contains("more than 2"));
        assert!(
            json(&"[".repeat(100_000), 9)
                .unwrap_err()
                .contains("deeper")
        );
        assert!(
            json("[1.2.3]", 9)
                .unwrap_err()
                .contains("`1.2.3` is not a number")
        );
    }

    /// A `.npy` file (version 1.0) of `descr`, `shape` and raw little-endian data.
    pub(crate) fn npy_bytes(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
        let f = if fortran { "True" } else { "False" };
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': {f}, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend((h.len() as u16).to_le_bytes());
        b.extend(h.as_bytes());
        b.extend(data);
        b
    }

    #[test]
    fn npy_dtypes() {
        let f8: Vec<u8> = [1.5f64, -2.0, 3.25, 4.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let d = npy(&npy_bytes("<f8", false, "(2, 2)", &f8), 100).unwrap();
        assert_eq!(
            (d.shape, d.values),
            (vec![2, 2], vec![1.5, -2.0, 3.25, 4.0])
        );
        let f4: Vec<u8> = [0.5f32, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(
            npy(&npy_bytes("<f4", false, "(2,)", &f4), 9)
                .unwrap()
                .values,
            vec![0.5, 2.0]
        );
        let i4: Vec<u8> = [-7i32].iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = npy(&npy_bytes("<i4", false, "()", &i4), 9).unwrap();
        assert_eq!((d.shape, d.values), (vec![], vec![-7.0]));
        let i8: Vec<u8> = [1i64, 2, 3].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(
            npy(&npy_bytes("<i8", false, "(3,)", &i8), 9)
                .unwrap()
                .values,
            vec![1., 2., 3.]
        );
        // Version 2.0: a 4-byte header length.
        let mut v2 = npy_bytes("<f8", false, "(2, 2)", &f8);
        let hl = u16::from_le_bytes([v2[8], v2[9]]) as u32;
        v2[6] = 2;
        v2.splice(8..10, hl.to_le_bytes());
        assert_eq!(npy(&v2, 100).unwrap().shape, vec![2, 2]);
    }

    #[test]
    fn npy_errors() {
        let f8: Vec<u8> = [1.0f64, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let e = npy(&npy_bytes("<f8", true, "(2,)", &f8), 9).unwrap_err();
        assert!(e.contains("Fortran"), "{e}");
        let e = npy(&npy_bytes("<c16", false, "(1,)", &f8), 9).unwrap_err();
        assert!(e.contains("unsupported dtype `<c16`"), "{e}");
        let e = npy(&npy_bytes(">f8", false, "(2,)", &f8), 9).unwrap_err();
        assert!(e.contains("big-endian"), "{e}");
        let e = npy(&npy_bytes("<f8", false, "(3,)", &f8), 9).unwrap_err();
        assert!(e.contains("announces 3 values"), "{e}");
        let e = npy(&npy_bytes("<f8", false, "(100000, 100000)", &f8), 9).unwrap_err();
        assert!(e.contains("over the size limit"), "{e}");
        assert!(npy(b"PK\x03\x04 not npy", 9).unwrap_err().contains("magic"));
        assert!(
            npy(&npy_bytes("<f8", false, "(0,)", &[]), 9)
                .unwrap_err()
                .contains("no values")
        );
        let mut short = npy_bytes("<f8", false, "(2,)", &f8);
        short.truncate(20);
        assert!(npy(&short, 9).is_err());
    }
}
