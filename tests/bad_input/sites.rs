//! Shared helpers of the parsers' bad-input property tests (`*/tests/parse_props.rs`), included
//! by path (`#[path = ".../tests/bad_input/sites.rs"] mod sites;`): numeric sites of a TOML
//! text, bad numbers to put there, and truncated or mutated copies of a valid file.
#![allow(dead_code)]

use proptest::prelude::*;

/// Every numeric literal of `key = value` lines (scalars and array elements) in a TOML text:
/// (byte range of the literal, the key, the enclosing `[table]` or "" at the top).
pub fn numeric_sites(text: &str) -> Vec<(std::ops::Range<usize>, String, String)> {
    let mut out = Vec::new();
    let mut table = String::new();
    let mut base = 0;
    for line in text.split_inclusive('\n') {
        let code = line.split('#').next().unwrap_or("");
        let t = code.trim();
        if t.starts_with('[') {
            table = t.trim_matches(|c| c == '[' || c == ']').to_string();
        } else if let Some((key, value)) = code.split_once('=') {
            let key = key.trim().to_string();
            let vstart = key_len_offset(code) + 1;
            let bytes = value.as_bytes();
            let mut i = 0;
            while i < bytes.len() {
                let starts = bytes[i].is_ascii_digit()
                    || (matches!(bytes[i], b'-' | b'+')
                        && bytes.get(i + 1).is_some_and(u8::is_ascii_digit));
                let inside_word =
                    i > 0 && (bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
                if starts && !inside_word && !in_string(value, i) {
                    let mut j = i + 1;
                    while j < bytes.len()
                        && (bytes[j].is_ascii_digit()
                            || matches!(bytes[j], b'.' | b'e' | b'E' | b'_')
                            || (matches!(bytes[j], b'+' | b'-')
                                && matches!(bytes[j - 1], b'e' | b'E')))
                    {
                        j += 1;
                    }
                    out.push((base + vstart + i..base + vstart + j, key.clone(), table.clone()));
                    i = j;
                } else {
                    i += 1;
                }
            }
        }
        base += line.len();
    }
    out
}

pub fn key_len_offset(code: &str) -> usize {
    code.find('=').unwrap_or(0)
}

/// Whether byte `i` of a TOML value lies inside a basic string.
pub fn in_string(value: &str, i: usize) -> bool {
    value.as_bytes()[..i].iter().filter(|&&b| b == b'"').count() % 2 == 1
}

/// The replacements of a numeric literal: non-finite, huge, overflowing.
pub const BAD_NUMBERS: [&str; 6] = ["nan", "inf", "-inf", "1e308", "-1e308", "1e400"];

pub fn substitute(text: &str, at: &std::ops::Range<usize>, with: &str) -> String {
    format!("{}{}{}", &text[..at.start], with, &text[at.end..])
}

/// A copy of `base` truncated at a random point, with random bytes overwritten, inserted or
/// deleted, or both.
pub fn mutated(base: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    let edits = proptest::collection::vec((0..len.max(1), any::<u8>(), 0u8..3), 1..8);
    (0..=len, edits, any::<bool>()).prop_map(move |(cut, edits, truncate)| {
        let mut b = base.clone();
        for (at, byte, op) in edits {
            let at = at.min(b.len());
            match op {
                0 if at < b.len() => b[at] = byte,
                1 => b.insert(at, byte),
                _ if at < b.len() => {
                    b.remove(at);
                }
                _ => b.push(byte),
            }
        }
        if truncate {
            b.truncate(cut);
        }
        b
    })
}

/// A prefix of `base` (every length equally likely).
pub fn truncated(base: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    (0..base.len()).prop_map(move |n| base[..n].to_vec())
}
