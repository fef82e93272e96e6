//! Bad input for the scenario parser (`Scenario::from_toml_str`): arbitrary, truncated and
//! mutated text gives `Ok` or an error naming the origin (and a line or a field), never a
//! panic; a non-finite or huge number in any numeric field of a shipped scenario gives an
//! error naming that field or what it breaks (or is a documented acceptance).

#[path = "../../../tests/bad_input/sites.rs"]
mod sites;

use proptest::prelude::*;
use sites::{BAD_NUMBERS, mutated, numeric_sites, substitute, truncated};
use uuv_sonar::scenario::Scenario;

const SHIPPED: [(&str, &str); 3] = [
    ("static-1.toml", include_str!("../../../scenarios/static-1.toml")),
    ("static-2.toml", include_str!("../../../scenarios/static-2.toml")),
    ("dynamic.toml", include_str!("../../../scenarios/dynamic.toml")),
];

/// A scenario with a polygon, a moving obstacle and a random generator: every branch of the
/// validation.
const RICH: &str = r#"
name = "rich"
time_limit_s = 300.0
[map]
width_m = 800.0
height_m = 1200.0
[start]
x_m = 100.0
y_m = 400.0
heading_deg = 10.0
speed_mps = 3.0
[target]
x_m = 1100.0
y_m = 400.0
radius_m = 12.0
[[obstacles]]
shape = "polygon"
vertices = [[600.0, 300.0], [640.0, 300.0], [640.0, 340.0]]
[[obstacles]]
shape = "rectangle"
center = [500.0, 500.0]
size = [30.0, 20.0]
rotation_deg = 30.0
velocity = [0.5, -1.0]
[random]
count = 5
seed = 7
side_range_m = [20.0, 30.0]
clear_zone_m = 50.0
rotated = true
"#;

/// `Ok`, or an error that starts with the origin and says something after it.
fn check(text: &str) -> Option<String> {
    match Scenario::from_toml_str(text, "s.toml") {
        Ok(_) => None,
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("s.toml:"), "{msg}");
            assert!(msg.len() > "s.toml: x".len(), "{msg}");
            assert!(!msg.contains('\n'), "one line: {msg}");
            Some(msg)
        }
    }
}

fn all_files() -> Vec<&'static str> {
    SHIPPED.iter().map(|(_, t)| *t).chain(std::iter::once(RICH)).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn arbitrary_text_never_panics(text in any::<String>()) {
        check(&text);
    }

    #[test]
    fn mutated_scenarios_never_panic(
        which in 0usize..4,
        a in mutated(RICH.as_bytes().to_vec()),
        b in mutated(SHIPPED[0].1.as_bytes().to_vec()),
        c in truncated(SHIPPED[2].1.as_bytes().to_vec()),
    ) {
        let bytes = [&a, &b, &c, &a][which];
        check(&String::from_utf8_lossy(bytes));
    }

    #[test]
    fn any_number_anywhere_never_panics(file in 0usize..4, site in 0usize..4096, v in any::<f64>()) {
        let text = all_files()[file];
        let sites = numeric_sites(text);
        let (at, _, _) = &sites[site % sites.len()];
        check(&substitute(text, at, &format!("{v:?}")));
        check(&substitute(text, at, &format!("{v:e}")));
    }

    #[test]
    fn any_integer_in_random_never_panics(count in any::<u64>(), seed in any::<u64>()) {
        let text = RICH.replace("count = 5", &format!("count = {}", count % 20_000))
            .replace("seed = 7", &format!("seed = {}", seed >> 1));
        check(&text);
    }
}

/// Every prefix of every file: the whole scenario or an error naming the file.
#[test]
fn every_truncation_is_an_error_or_parses() {
    for text in all_files() {
        for n in (0..text.len()).filter(|&n| text.is_char_boundary(n)) {
            check(&text[..n]);
        }
    }
}

/// NaN, +-inf, +-1e308, 1e400 in every numeric field of every file: an error naming the field
/// (`table.key`, `obstacles[i].key`), the thing it breaks (`start`, `target`, `obstacles[i]`,
/// `random`), or the line (a type error, e.g. a float for `count`). Accepted, documented: a
/// huge finite heading, rotation, speed, target radius, clear zone or obstacle velocity (they
/// stay finite; the vehicle's own limits and the world's reflection bound what they do).
#[test]
fn bad_numbers_in_every_field_name_the_field() {
    let accepted_huge =
        ["heading_deg", "speed_mps", "radius_m", "rotation_deg", "velocity", "clear_zone_m"];
    let mut checked = 0;
    for text in all_files() {
        for (at, key, table) in numeric_sites(text) {
            let line = text[..at.start].matches('\n').count() + 1;
            for bad in BAD_NUMBERS {
                checked += 1;
                let t = substitute(text, &at, bad);
                let Some(msg) = check(&t) else {
                    assert!(
                        bad.ends_with("1e308") && accepted_huge.contains(&key.as_str()),
                        "{table}.{key} = {bad} accepted"
                    );
                    continue;
                };
                let table = table.trim_matches(|c| c == '[' || c == ']');
                let named = msg.contains(&format!("field `{table}.{key}`"))
                    || msg.contains(&format!("field `{key}`"))
                    || (table == "obstacles" && msg.contains(&format!("].{key}")))
                    || msg.contains(&format!("s.toml:{line}:"));
                let broken = ["`start`", "`target`", "`random`", "`random.side_range_m`"]
                    .iter()
                    .any(|f| msg.contains(f))
                    || (table == "obstacles" && msg.contains("field `obstacles["));
                assert!(named || broken, "{table}.{key} = {bad}: {msg}");
                if !bad.ends_with("1e308") {
                    // a non-finite value is caught by the field's own check or the parser
                    assert!(named, "{table}.{key} = {bad}: {msg}");
                }
            }
        }
    }
    assert!(checked > 300, "{checked}");
}

/// The fixed limits: one day of mission, 1000 km of map.
#[test]
fn huge_time_limit_and_map_are_errors_naming_the_field() {
    let msg = check(&RICH.replace("time_limit_s = 300.0", "time_limit_s = 1e9")).unwrap();
    assert!(msg.contains("field `time_limit_s`: must be at most 86400"), "{msg}");
    let msg = check(&RICH.replace("width_m = 800.0", "width_m = 1e7")).unwrap();
    assert!(msg.contains("field `map.width_m`: must be at most"), "{msg}");
}
