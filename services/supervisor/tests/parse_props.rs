//! Bad input for the runtime configuration parser (`RuntimeConfig::from_toml_str`) and the
//! `--fault ROLE:SPEC` parser: arbitrary, truncated and mutated text gives `Ok` or an error
//! naming the origin, never a panic; a non-finite or huge number in any numeric field of
//! `config/runtime.toml` gives an error naming that field, and whatever validates converts
//! to the durations the supervisor uses without panicking.

#[path = "../../../tests/bad_input/sites.rs"]
mod sites;

use proptest::prelude::*;
use sites::{BAD_NUMBERS, mutated, numeric_sites, substitute};
use uuv_supervisor::config::{RuntimeConfig, parse_fault_arg};

const SHIPPED: &str = include_str!("../../../config/runtime.toml");

/// Parses; on success, derives every duration the supervisor computes from the config
/// (`Duration::from_secs_f64` panics on a huge value, the bug this test found).
fn check(text: &str) {
    match RuntimeConfig::from_toml_str(text, "rt.toml") {
        Ok(cfg) => {
            let _ = (cfg.period_wall(), cfg.budget_wall(true), cfg.budget_wall(false));
            let l = &cfg.liveness;
            for s in [
                l.heartbeat_interval_s,
                l.liveness_timeout_s,
                l.ready_timeout_s,
                l.supervisor_timeout_s,
                l.stop_timeout_s,
                l.monitor_interval_s,
                cfg.restart.window_s,
                cfg.restart.backoff_initial_s,
                cfg.restart.backoff_max_s,
            ] {
                let _ = std::time::Duration::from_secs_f64(s);
            }
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.starts_with("invalid runtime config rt.toml: "), "{msg}");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn arbitrary_text_never_panics(text in any::<String>()) {
        check(&text);
    }

    #[test]
    fn mutated_shipped_file_never_panics(bytes in mutated(SHIPPED.as_bytes().to_vec())) {
        check(&String::from_utf8_lossy(&bytes));
    }

    #[test]
    fn any_value_of_any_numeric_key_never_panics(site in 0usize..64, v in any::<f64>()) {
        let sites = numeric_sites(SHIPPED);
        let (at, _, _) = &sites[site % sites.len()];
        check(&substitute(SHIPPED, at, &format!("{v:?}")));
    }

    #[test]
    fn any_fault_arg_never_panics(
        arg in "[a-z]{0,10}:?[a-z-]{0,12}(,[a-z_]{0,9}=?[-0-9.e a-z]{0,8}){0,4}",
    ) {
        let _ = parse_fault_arg(&arg);
    }

    #[test]
    fn fault_arg_numbers_never_panic(
        kind in prop::sample::select(vec!["stall", "slow", "hang", "corrupt", "exit"]),
        key in prop::sample::select(vec!["at_cycle", "stall_s", "delay_ms", "cycles", "values"]),
        v in any::<f64>(),
    ) {
        let _ = parse_fault_arg(&format!("sonar:{kind},at_cycle=3,{key}={v:?}"));
        let _ = parse_fault_arg(&format!("inference:{kind},{key}={v}"));
    }
}

#[test]
fn every_truncation_is_valid_or_an_error_naming_the_file() {
    for n in 0..SHIPPED.len() {
        check(&SHIPPED[..n]);
    }
}

/// NaN, +-inf, +-1e308, 1e400 in each numeric key: an error naming the key (`table.key` for a
/// range error; for a type error, such as a float in an integer key, the TOML parser's message
/// quotes the line).
#[test]
fn bad_numbers_in_every_field_name_the_field() {
    let sites = numeric_sites(SHIPPED);
    assert_eq!(sites.len(), 14, "numeric keys of config/runtime.toml");
    for (at, key, table) in sites {
        for bad in BAD_NUMBERS {
            let text = substitute(SHIPPED, &at, bad);
            let msg = match RuntimeConfig::from_toml_str(&text, "rt.toml") {
                Ok(_) => panic!("{table}.{key} = {bad} accepted"),
                Err(e) => e.to_string(),
            };
            assert!(
                msg.contains(&format!("{table}.{key}")) || msg.contains(&format!("{key} = {bad}")),
                "{table}.{key} = {bad}: {msg}"
            );
        }
    }
}

/// Zero and negative durations and time scales are errors naming the field; a tiny positive
/// duration is legitimate, a tiny time scale is not (one period would last for ages).
#[test]
fn tiny_and_negative_values_name_the_field() {
    for (table, key) in
        [("clock", "time_scale"), ("clock", "cycle_budget_s"), ("restart", "window_s")]
    {
        for v in ["0.0", "-1.0", "1e-300"] {
            let text = format!("[{table}]\n{key} = {v}\n");
            match RuntimeConfig::from_toml_str(&text, "rt.toml") {
                Ok(_) if v == "1e-300" && key != "time_scale" => check(&text),
                Ok(_) => panic!("{table}.{key} = {v} accepted"),
                Err(e) => assert!(e.to_string().contains(&format!("{table}.{key}")), "{e}"),
            }
        }
    }
}
