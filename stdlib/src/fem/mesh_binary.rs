//! The binary variants of Gmsh's `.msh` formats 4.1 and 2.2 (`Mesh.Binary = 1`, or
//! `gmsh -bin`): the same sections as the ASCII files, with the numbers of `$Entities`,
//! `$Nodes` and `$Elements` written as raw `int`, `size_t` and `double` values in the
//! byte order announced by the header's binary `1`. `$PhysicalNames` and the section
//! markers stay ASCII lines. The result is the same [`Raw`] mesh the ASCII reader builds,
//! so both go through the same checks; errors name the byte offset of the field.

use super::mesh::{MeshError, Raw, bad_coordinates, element_kind, physical_name};
use std::collections::HashMap;

/// Reads the fields of a binary `.msh` file in its byte order.
struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    big_endian: bool,
    /// Bytes of a `size_t` (the header's data-size: 4 or 8).
    size_t: usize,
}

fn at<T>(pos: usize, message: impl Into<String>) -> Result<T, MeshError> {
    Err(MeshError {
        line: 0,
        message: format!("byte {pos}: {}", message.into()),
    })
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], MeshError> {
        if self.bytes.len() - self.pos < n {
            return at(self.pos, format!("unexpected end of file, expected {what}"));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn word<const N: usize>(&mut self, what: &str) -> Result<[u8; N], MeshError> {
        let mut b: [u8; N] = self.take(N, what)?.try_into().expect("N bytes");
        if self.big_endian {
            b.reverse();
        }
        Ok(b)
    }

    fn int(&mut self, what: &str) -> Result<i32, MeshError> {
        Ok(i32::from_le_bytes(self.word::<4>(what)?))
    }

    fn size(&mut self, what: &str) -> Result<u64, MeshError> {
        if self.size_t == 4 {
            Ok(u64::from(u32::from_le_bytes(self.word::<4>(what)?)))
        } else {
            Ok(u64::from_le_bytes(self.word::<8>(what)?))
        }
    }

    /// A `size_t` count, bounded by what the rest of the file can hold at `each` bytes per
    /// item (so a corrupted count is an error, not an allocation).
    fn count(&mut self, each: usize, what: &str) -> Result<usize, MeshError> {
        let pos = self.pos;
        let n = self.size(what)?;
        let left = (self.bytes.len() - self.pos) as u64;
        if n.saturating_mul(each.max(1) as u64) > left {
            return at(
                pos,
                format!(
                    "unexpected end of file: {what} is {n}, more than the {left} bytes left can hold"
                ),
            );
        }
        Ok(n as usize)
    }

    fn double(&mut self, what: &str) -> Result<f64, MeshError> {
        Ok(f64::from_le_bytes(self.word::<8>(what)?))
    }

    /// The next ASCII line (without its `\r\n` or `\n`), skipping blank ones.
    fn line(&mut self, what: &str) -> Result<&'a str, MeshError> {
        loop {
            if self.pos >= self.bytes.len() {
                return at(self.pos, format!("unexpected end of file, expected {what}"));
            }
            let rest = &self.bytes[self.pos..];
            let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
            let start = self.pos;
            self.pos += (end + 1).min(rest.len());
            let Ok(s) = std::str::from_utf8(&rest[..end]) else {
                return at(start, format!("expected {what}, found binary data"));
            };
            let s = s.trim();
            if !s.is_empty() {
                return Ok(s);
            }
        }
    }

    /// A count written as an ASCII line (format 2.2's node and element counts, the
    /// number of physical names).
    fn ascii_count(&mut self, what: &str) -> Result<usize, MeshError> {
        let p = self.pos;
        let l = self.line(what)?;
        l.parse::<usize>().or_else(|_| {
            at(
                p,
                format!("expected {what}, found `{}`", super::mesh::clip(l)),
            )
        })
    }

    fn expect(&mut self, tag: &str) -> Result<(), MeshError> {
        let pos = self.pos;
        let l = self.line(tag)?;
        if l == tag {
            Ok(())
        } else {
            at(
                pos,
                format!("expected `{tag}`, found `{}`", super::mesh::clip(l)),
            )
        }
    }
}

/// Parses a binary `.msh` file whose format line (`4.1 1 8` or `2.2 1 8`) has been read:
/// `pos` is the offset just after that line, `v4` the version, `size_t` the data-size.
pub(crate) fn parse(bytes: &[u8], pos: usize, v4: bool, size_t: usize) -> Result<Raw, MeshError> {
    if size_t != 4 && size_t != 8 {
        return at(pos, format!("unsupported data-size {size_t} (4 or 8)"));
    }
    let mut c = Cursor {
        bytes,
        pos,
        big_endian: false,
        size_t,
    };
    let one = c.take(4, "the binary 1 that gives the byte order")?;
    c.big_endian = match one {
        [1, 0, 0, 0] => false,
        [0, 0, 0, 1] => true,
        _ => return at(pos, "expected the binary integer 1 after the format line"),
    };
    c.expect("$EndMeshFormat")?;
    let mut raw = Raw::default();
    let mut phys: HashMap<(usize, i64), Vec<i32>> = HashMap::new();
    let (mut seen_nodes, mut seen_elems) = (false, false);
    while c.pos < c.bytes.len() {
        let start = c.pos;
        let Ok(l) = c.line("a section") else { break };
        match l {
            "$PhysicalNames" => {
                let count = c.ascii_count("the number of physical names")?;
                for _ in 0..count {
                    let p = c.pos;
                    let l = c.line("a physical name `dim tag \"name\"`")?;
                    raw.names.push(physical_name(l).or_else(|m| at(p, m))?);
                }
                c.expect("$EndPhysicalNames")?;
            }
            "$Entities" if v4 => {
                entities(&mut c, &mut phys)?;
                c.expect("$EndEntities")?;
            }
            "$Nodes" => {
                if v4 {
                    nodes4(&mut c, &mut raw)?;
                } else {
                    nodes2(&mut c, &mut raw)?;
                }
                c.expect("$EndNodes")?;
                seen_nodes = true;
            }
            "$Elements" => {
                if v4 {
                    elements4(&mut c, &mut raw, &phys)?;
                } else {
                    elements2(&mut c, &mut raw)?;
                }
                c.expect("$EndElements")?;
                seen_elems = true;
            }
            "$PartitionedEntities" => return at(start, "partitioned meshes are not supported"),
            s if s.starts_with('$') && !s.starts_with("$End") => {
                // A section this reader does not use: find its end marker.
                let end = format!("\n$End{}", &s[1..]);
                let rest = &c.bytes[c.pos..];
                match rest.windows(end.len()).position(|w| w == end.as_bytes()) {
                    Some(k) => c.pos += k + end.len(),
                    None => return at(start, format!("section `{s}` has no `$End{}`", &s[1..])),
                }
            }
            s => {
                return at(
                    start,
                    format!(
                        "expected a section start `$Name`, found `{}`",
                        super::mesh::clip(s)
                    ),
                );
            }
        }
    }
    if !seen_nodes {
        return at(c.pos, "the file has no $Nodes section");
    }
    if !seen_elems {
        return at(c.pos, "the file has no $Elements section");
    }
    Ok(raw)
}

fn entities(
    c: &mut Cursor<'_>,
    phys: &mut HashMap<(usize, i64), Vec<i32>>,
) -> Result<(), MeshError> {
    let mut counts = [0usize; 4];
    for k in &mut counts {
        *k = c.count(4, "an entity count")?;
    }
    for (dim, &n) in counts.iter().enumerate() {
        for _ in 0..n {
            let tag = c.int("an entity tag")?;
            for _ in 0..if dim == 0 { 3 } else { 6 } {
                c.double("an entity's coordinates")?;
            }
            let np = c.count(4, "an entity's number of physical tags")?;
            let mut tags = Vec::with_capacity(np);
            for _ in 0..np {
                tags.push(c.int("a physical tag")?);
            }
            if dim > 0 {
                let nb = c.count(4, "an entity's number of bounding entities")?;
                c.take(4 * nb, "bounding entity tags")?;
            }
            phys.insert((dim, i64::from(tag)), tags);
        }
    }
    Ok(())
}

fn nodes4(c: &mut Cursor<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let blocks = c.count(12, "the number of node blocks")?;
    let total = c.count(0, "the number of nodes")?;
    c.size("the smallest node tag")?;
    c.size("the largest node tag")?;
    for _ in 0..blocks {
        let _dim = c.int("a node block's dimension")?;
        let _tag = c.int("a node block's entity")?;
        let at_param = c.pos;
        let parametric = c.int("a node block's parametric flag")?;
        if parametric != 0 {
            return at(at_param, "parametric node coordinates are not supported");
        }
        let count = c.count(c.size_t + 24, "a node block's count")?;
        for _ in 0..count {
            let t = c.size("a node tag")?;
            raw.node_tags.push(t as usize);
        }
        let first = raw.node_tags.len() - count;
        for k in 0..count {
            let p = c.pos;
            let x = [
                c.double("a node's x")?,
                c.double("a node's y")?,
                c.double("a node's z")?,
            ];
            if let Some(why) = bad_coordinates(&x) {
                return at(p, format!("node {} has {why}", raw.node_tags[first + k]));
            }
            raw.coords.push(x);
        }
    }
    if raw.node_tags.len() != total {
        return at(
            c.pos,
            format!(
                "the header announces {total} nodes but the blocks hold {}",
                raw.node_tags.len()
            ),
        );
    }
    Ok(())
}

fn elements4(
    c: &mut Cursor<'_>,
    raw: &mut Raw,
    phys: &HashMap<(usize, i64), Vec<i32>>,
) -> Result<(), MeshError> {
    let blocks = c.count(12, "the number of element blocks")?;
    let total = c.count(0, "the number of elements")?;
    c.size("the smallest element tag")?;
    c.size("the largest element tag")?;
    let mut seen = 0usize;
    for _ in 0..blocks {
        let dim = c.int("an element block's dimension")?;
        let etag = c.int("an element block's entity")?;
        let ty_at = c.pos;
        let ty = c.int("an element block's type")?;
        let kind = element_kind(i64::from(ty)).or_else(|m| at(ty_at, m))?;
        let count = c.count((1 + kind.nodes) * c.size_t, "an element block's count")?;
        let tags = phys
            .get(&(dim.max(0) as usize, i64::from(etag)))
            .cloned()
            .unwrap_or_default();
        for _ in 0..count {
            let p = c.pos;
            c.size("an element tag")?;
            let mut v = Vec::with_capacity(kind.nodes);
            for _ in 0..kind.nodes {
                v.push(c.size("an element's node")? as usize);
            }
            kind.push(raw, &v, &tags, etag, p);
        }
        seen += count;
    }
    if seen != total {
        return at(
            c.pos,
            format!("the header announces {total} elements but the blocks hold {seen}"),
        );
    }
    Ok(())
}

fn nodes2(c: &mut Cursor<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let p = c.pos;
    let count = c.ascii_count("the number of nodes")?;
    if count.saturating_mul(28) > c.bytes.len() - c.pos {
        return at(
            p,
            format!("unexpected end of file: {count} nodes announced, more than the rest can hold"),
        );
    }
    for _ in 0..count {
        let p = c.pos;
        let t = c.int("a node tag")?;
        let x = [
            c.double("a node's x")?,
            c.double("a node's y")?,
            c.double("a node's z")?,
        ];
        if t < 0 {
            return at(p, format!("expected a node tag, found {t}"));
        }
        if let Some(why) = bad_coordinates(&x) {
            return at(p, format!("node {t} has {why}"));
        }
        raw.node_tags.push(t as usize);
        raw.coords.push(x);
    }
    Ok(())
}

fn elements2(c: &mut Cursor<'_>, raw: &mut Raw) -> Result<(), MeshError> {
    let total = c.ascii_count("the number of elements")?;
    let mut seen = 0usize;
    while seen < total {
        let ty_at = c.pos;
        let ty = c.int("an element header's type")?;
        let follow_at = c.pos;
        let follow = c.int("an element header's count")?;
        let ntags = c.int("an element header's number of tags")?;
        let kind = element_kind(i64::from(ty)).or_else(|m| at(ty_at, m))?;
        if follow <= 0 || ntags < 0 || follow as usize > total - seen {
            return at(
                follow_at,
                format!(
                    "an element header announces {follow} elements with {ntags} tags ({} of {total} elements left)",
                    total - seen
                ),
            );
        }
        let (follow, ntags) = (follow as usize, ntags as usize);
        let each = 4 * (1 + ntags + kind.nodes);
        if follow.saturating_mul(each) > c.bytes.len() - c.pos {
            return at(
                follow_at,
                format!(
                    "unexpected end of file: {follow} elements announced, more than the rest can hold"
                ),
            );
        }
        for _ in 0..follow {
            let p = c.pos;
            c.int("an element tag")?;
            let (mut first, mut entity) = (0, 0);
            for k in 0..ntags {
                let t = c.int("an element's tag")?;
                match k {
                    0 => first = t,
                    1 => entity = t,
                    _ => {}
                }
            }
            let mut v = Vec::with_capacity(kind.nodes);
            for _ in 0..kind.nodes {
                let n = c.int("an element's node")?;
                v.push(n.max(0) as usize);
            }
            kind.push(raw, &v, &[first], entity, p);
        }
        seen += follow;
    }
    Ok(())
}
