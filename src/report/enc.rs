//! How the report's data reach the page: every data file is a script that hands its payload
//! to `MOGRAS.data(name, payload)`, loaded by a `<script>` tag (a page opened from `file://`
//! may load scripts from its folder, but not fetch files). Binary arrays travel as base64 of
//! zlib-compressed little-endian bytes, which the page inflates with the browser's
//! `DecompressionStream`.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

const B64: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Standard base64 with padding.
pub fn base64(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        out.push(B64[(n >> 18) as usize & 63] as char);
        out.push(B64[(n >> 12) as usize & 63] as char);
        out.push(if chunk.len() > 1 { B64[(n >> 6) as usize & 63] as char } else { '=' });
        out.push(if chunk.len() > 2 { B64[n as usize & 63] as char } else { '=' });
    }
    out
}

/// zlib (RFC 1950) compression, as `DecompressionStream("deflate")` reads it.
pub fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::ZlibEncoder::new(Vec::with_capacity(bytes.len() / 3), flate2::Compression::new(6));
    e.write_all(bytes).expect("writing to memory");
    e.finish().expect("writing to memory")
}

/// A packed array as the page reads it: `{"z": base64(zlib(bytes)), "t": type, "n": length}`.
pub fn packed(bytes: &[u8], ty: &str, n: usize) -> serde_json::Value {
    serde_json::json!({ "z": base64(&zlib(bytes)), "t": ty, "n": n })
}

pub fn f32_bytes(v: impl IntoIterator<Item = f32>) -> Vec<u8> {
    v.into_iter().flat_map(f32::to_le_bytes).collect()
}

pub fn u32_bytes(v: impl IntoIterator<Item = u32>) -> Vec<u8> {
    v.into_iter().flat_map(u32::to_le_bytes).collect()
}

pub fn i16_bytes(v: impl IntoIterator<Item = i16>) -> Vec<u8> {
    v.into_iter().flat_map(i16::to_le_bytes).collect()
}

pub fn u16_bytes(v: impl IntoIterator<Item = u16>) -> Vec<u8> {
    v.into_iter().flat_map(u16::to_le_bytes).collect()
}

/// The script text of a data file.
pub fn script(name: &str, payload: &serde_json::Value) -> String {
    // `</` would end an inline script; escaping it keeps the text safe in either use.
    let json = serde_json::to_string(payload).expect("json").replace("</", "<\\/");
    format!("MOGRAS.data({},{json});\n", serde_json::to_string(name).expect("json"))
}

/// Writes a data file `path` (under the report folder).
pub fn write_script(path: &Path, name: &str, payload: &serde_json::Value) -> Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    std::fs::write(path, script(name, payload)).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_the_standard_alphabet_and_padding() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
        assert_eq!(base64(&[0xff, 0xfe, 0x00]), "//4A");
    }

    #[test]
    fn zlib_round_trips() {
        let data: Vec<u8> = (0..10_000u32).map(|i| (i % 251) as u8).collect();
        let z = zlib(&data);
        let mut d = flate2::read::ZlibDecoder::new(&z[..]);
        let mut back = Vec::new();
        std::io::Read::read_to_end(&mut d, &mut back).unwrap();
        assert_eq!(back, data);
    }

    #[test]
    fn scripts_cannot_close_a_script_tag() {
        let s = script("x", &serde_json::json!({ "a": "</script>" }));
        assert!(!s.contains("</script>"));
        assert!(s.starts_with("MOGRAS.data(\"x\","));
    }
}
