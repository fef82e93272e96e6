//! The controller in closed loop with the vehicle model, exactly as the decision cycle runs it
//! (10 Hz ticks, `integrate` over 0.1 s), on both presets and on an open-loop unstable
//! variant of the NPS AUV.

use std::path::{Path, PathBuf};

use uuv_control::{
    CONTROL_DT_S, ControlError, ControllerConfig, HeadingSpeedController, Setpoint, wrap_angle,
};
use uuv_dynamics::{State, Thrust, VehicleParams, integrate};

fn root() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).to_path_buf()
}

fn npsauv() -> VehicleParams {
    VehicleParams::load(&root().join("config/vehicles/npsauv.toml")).unwrap()
}

fn cybership2() -> VehicleParams {
    VehicleParams::load(&root().join("config/vehicles/cybership2.toml")).unwrap()
}

/// The NPS AUV with Healey's total derivatives put into eq. 3 *and* eq. 4's added-mass terms
/// on top (the Munk moment counted twice): open-loop unstable at 8 kn. A plant the
/// controller must stabilise.
fn npsauv_unstable() -> VehicleParams {
    let mut p = npsauv();
    let u = p.cruise_speed_mps;
    p.d23 = 9189.40; // Y_r' rho/2 L^3 U
    p.d32 = -2266.73; // N_v' rho/2 L^3 U
    p.name = "NPS AUV, Munk moment counted twice".into();
    assert!(!p.sway_yaw_is_stable(u));
    p
}

struct Trace {
    t: Vec<f64>,
    s: Vec<State>,
    thrust: Vec<Thrust>,
}

fn fly(p: &VehicleParams, s0: State, sp: Setpoint, seconds: f64) -> Trace {
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), p);
    let ticks = (seconds / CONTROL_DT_S).round() as usize;
    let mut tr = Trace { t: vec![0.0], s: vec![s0], thrust: vec![] };
    let mut s = s0;
    for k in 0..ticks {
        let th = c.update(&s, &sp);
        assert!(th.tau_u.abs() <= p.tau_u_max_n && th.tau_r.abs() <= p.tau_r_max_nm, "{th:?}");
        s = integrate(p, &s, th, CONTROL_DT_S);
        assert!(s.is_finite(), "state diverged at tick {k}: {s:?}");
        tr.t.push((k + 1) as f64 * CONTROL_DT_S);
        tr.s.push(s);
        tr.thrust.push(th);
    }
    tr
}

struct StepMetrics {
    overshoot_frac: f64,
    settle_s: f64,
    final_err_rad: f64,
    sign_changes_after_settle: usize,
}

fn heading_step(p: &VehicleParams, step_rad: f64, seconds: f64) -> StepMetrics {
    let u = p.cruise_speed_mps;
    let s0 = State { u, ..State::default() };
    let tr = fly(p, s0, Setpoint { heading_rad: step_rad, speed_mps: u }, seconds);
    let err: Vec<f64> = tr.s.iter().map(|s| wrap_angle(step_rad - s.psi)).collect();
    let sign = step_rad.signum();
    let overshoot = err.iter().map(|e| -e * sign).fold(0.0f64, f64::max);
    let band = 0.02 * step_rad.abs();
    let last_out = err.iter().rposition(|e| e.abs() > band).map_or(0, |i| i + 1);
    let settle_s = tr.t[last_out.min(tr.t.len() - 1)];
    // sign changes after settling, ignoring the numerical noise floor (0.01 deg)
    let mut changes = 0;
    let mut prev = 0.0f64;
    for e in &err[last_out..] {
        if e.abs() < 0.01f64.to_radians() {
            continue;
        }
        if prev != 0.0 && e.signum() != prev.signum() {
            changes += 1;
        }
        prev = *e;
    }
    StepMetrics {
        overshoot_frac: overshoot / step_rad.abs(),
        settle_s,
        final_err_rad: err.last().unwrap().abs(),
        sign_changes_after_settle: changes,
    }
}

fn assert_step(p: &VehicleParams, deg: f64, seconds: f64, max_settle_s: f64) {
    let m = heading_step(p, deg.to_radians(), seconds);
    let what = format!("{} step {deg} deg", p.name);
    assert!(m.overshoot_frac < 0.005, "{what}: overshoot {:.4}", m.overshoot_frac);
    assert!(m.settle_s < max_settle_s, "{what}: settles (2 %) at {} s", m.settle_s);
    assert!(m.final_err_rad < 0.002 * deg.to_radians().abs(), "{what}: final {}", m.final_err_rad);
    assert!(
        m.sign_changes_after_settle <= 1,
        "{what}: {} sign changes",
        m.sign_changes_after_settle
    );
}

#[test]
fn heading_steps_of_30_and_90_deg_settle_without_oscillation() {
    let p = npsauv();
    assert_step(&p, 30.0, 60.0, 10.0);
    assert_step(&p, 90.0, 60.0, 15.0);
    assert_step(&p, -90.0, 60.0, 15.0);
    // across the +-180 deg wrap: the short way round
    assert_step(&p, 170.0, 80.0, 25.0);
}

#[test]
fn heading_steps_settle_on_open_loop_unstable_vehicles() {
    // the artificial unstable NPS variant and CyberShip II (unstable with linear damping)
    let q = npsauv_unstable();
    assert_step(&q, 30.0, 60.0, 10.0);
    assert_step(&q, 90.0, 60.0, 20.0);
    let c = cybership2();
    assert!(!c.sway_yaw_is_stable(c.cruise_speed_mps));
    assert_step(&c, 30.0, 200.0, 120.0);
    assert_step(&c, -90.0, 500.0, 400.0);
}

#[test]
fn a_large_heading_step_is_flown_at_the_turn_rate_limit() {
    let p = npsauv();
    let c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let u = p.cruise_speed_mps;
    let r_lim = c.turn_rate_limit(u);
    let r_ss = p.steady_turn_rate(u, p.tau_r_max_nm).unwrap();
    assert!((r_lim - 0.8 * r_ss).abs() < 1e-12);
    let tr =
        fly(&p, State { u, ..State::default() }, Setpoint { heading_rad: 3.0, speed_mps: u }, 10.0);
    let r_max = tr.s.iter().map(|s| s.r).fold(0.0, f64::max);
    assert!(r_max <= r_lim * 1.01 && r_max >= r_lim * 0.98, "r_max {r_max} vs limit {r_lim}");
    // radius of the controlled turn (speed over ground / yaw rate) is written in the doc
    let s = tr.s.last().unwrap();
    let radius = (s.u * s.u + s.v * s.v).sqrt() / s.r;
    let doc = std::fs::read_to_string(root().join("docs/vehicle-model.md")).unwrap();
    let written = format!("{radius:.1} m");
    assert!(doc.contains(&written), "doc lacks the controlled turning radius {written}");
    assert!((radius - 18.8).abs() < 0.05, "{radius}");
}

fn perturbation_decays(p: &VehicleParams, v0: f64, r0: f64, seconds: f64) {
    let u = p.cruise_speed_mps;
    let s0 = State { u, v: v0, r: r0, ..State::default() };
    let tr = fly(p, s0, Setpoint { heading_rad: 0.0, speed_mps: u }, seconds);
    let s = tr.s.last().unwrap();
    assert!(s.v.abs() < 1e-3 * v0.abs().max(r0.abs()), "{}: v {}", p.name, s.v);
    assert!(s.r.abs() < 1e-3 * r0.abs(), "{}: r {}", p.name, s.r);
    assert!(wrap_angle(s.psi).abs() < 1e-3, "{}: psi {}", p.name, s.psi);
    assert!((s.u - u).abs() < 1e-3 * u, "{}: u {}", p.name, s.u);
}

#[test]
fn a_sway_yaw_perturbation_decays_under_control() {
    perturbation_decays(&npsauv(), 0.5, 0.1, 60.0);
    perturbation_decays(&npsauv_unstable(), 0.5, 0.1, 60.0);
    // CyberShip II's sway, the zero dynamics under a held yaw rate, decays at d22/m22 = 0.026/s
    perturbation_decays(&cybership2(), 0.05, 0.01, 400.0);
}

#[test]
fn without_control_the_unstable_vehicles_diverge() {
    // the same perturbation with the moment held at zero grows: the stabilisation is real
    for (p, v0, r0) in [(npsauv_unstable(), 0.5, 0.1), (cybership2(), 0.05, 0.01)] {
        let u = p.cruise_speed_mps;
        let s0 = State { u, v: v0, r: r0, ..State::default() };
        let s = integrate(&p, &s0, Thrust { tau_u: p.d11 * u, tau_r: 0.0 }, 20.0);
        assert!(s.r.abs() > 10.0 * r0.abs(), "{}: r {}", p.name, s.r);
    }
}

#[test]
fn speed_steps_track_without_overshoot() {
    let p = npsauv();
    for (from, to) in [(4.115, 2.0), (2.0, 4.115), (0.0, 4.115)] {
        let s0 = State { u: from, ..State::default() };
        let tr = fly(&p, s0, Setpoint { heading_rad: 0.0, speed_mps: to }, 60.0);
        let s = tr.s.last().unwrap();
        assert!((s.u - to).abs() < 1e-3, "{from}->{to}: u {}", s.u);
        let beyond = tr.s.iter().map(|s| (s.u - to) * (to - from).signum()).fold(0.0, f64::max);
        assert!(beyond < 0.02 * (to - from).abs(), "{from}->{to}: overshoot {beyond}");
        // 90 % of the step within 25 s (acceleration at full thrust is only ~0.15 m/s^2)
        let k = (25.0 / CONTROL_DT_S) as usize;
        assert!(((tr.s[k].u - from) / (to - from)) > 0.9, "{from}->{to}: slow");
    }
    // a speed beyond the thrust limit is clamped to the top speed tau_u_max / d11
    let tr = fly(&p, State::default(), Setpoint { heading_rad: 0.0, speed_mps: 50.0 }, 300.0);
    let top = p.tau_u_max_n / p.d11;
    assert!((tr.s.last().unwrap().u - top).abs() < 1e-2 * top);
}

#[test]
fn thrust_stays_within_limits_and_finite_for_any_input() {
    let p = npsauv();
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let values = [-1e6, -3.0, -0.5, 0.0, 0.4, 2.0, 1e6, f64::NAN, f64::INFINITY];
    for &a in &values {
        for &b in &values {
            for &d in &values {
                let s = State { x: 0.0, y: 0.0, psi: a, u: b, v: d, r: a * 0.01 };
                let sp = Setpoint { heading_rad: d, speed_mps: b };
                let th = c.update(&s, &sp);
                assert!(th.tau_u.is_finite() && th.tau_r.is_finite(), "{s:?} {sp:?} -> {th:?}");
                assert!(th.tau_u.abs() <= p.tau_u_max_n && th.tau_r.abs() <= p.tau_r_max_nm);
            }
        }
    }
}

#[test]
fn reset_clears_the_integrators() {
    let p = npsauv();
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let s = State { u: 3.0, psi: 0.01, ..State::default() };
    let sp = Setpoint { heading_rad: 0.0, speed_mps: 3.5 };
    let first = c.update(&s, &sp);
    for _ in 0..50 {
        c.update(&s, &sp);
    }
    assert_ne!(c.update(&s, &sp), first);
    c.reset();
    assert_eq!(c.update(&s, &sp), first);
}

// ---- fail-safe ----

#[test]
fn fail_safe_holds_the_current_heading_not_the_stale_turn() {
    let p = npsauv();
    let c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let s = State { psi: 0.7, u: 4.0, r: 0.15, ..State::default() };
    let stale = Setpoint { heading_rad: 1.6, speed_mps: 4.115 };
    let safe = 0.5 * p.cruise_speed_mps;
    // fresh guidance passes through
    assert_eq!(c.fail_safe_setpoint(&s, Some(&stale), 0), stale);
    // first miss: current heading, safe speed
    let first = c.fail_safe_setpoint(&s, Some(&stale), 1);
    assert_eq!(first, Setpoint { heading_rad: 0.7, speed_mps: safe });
    // later misses keep the latched heading although the vehicle has turned on
    let later = State { psi: 0.9, ..s };
    for misses in [2, 5, 100] {
        assert_eq!(c.fail_safe_setpoint(&later, Some(&first), misses), first);
    }
    // never speeds up: a slower last command is kept
    let slow = Setpoint { heading_rad: 1.0, speed_mps: 1.0 };
    assert_eq!(c.fail_safe_setpoint(&s, Some(&slow), 1).speed_mps, 1.0);
    // no last setpoint, or a corrupt one: hold the current heading
    assert_eq!(c.fail_safe_setpoint(&s, None, 3), Setpoint { heading_rad: 0.7, speed_mps: safe });
    let nan = Setpoint { heading_rad: f64::NAN, speed_mps: 2.0 };
    assert_eq!(c.fail_safe_setpoint(&s, Some(&nan), 2).heading_rad, 0.7);
    assert_eq!(c.fail_safe_setpoint(&s, None, 0).speed_mps, p.cruise_speed_mps);
}

#[test]
fn flying_the_fail_safe_settles_on_the_latched_heading_at_safe_speed() {
    let p = npsauv();
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let u = p.cruise_speed_mps;
    // mid-turn towards 90 deg when guidance stops
    let mut s = State { u, ..State::default() };
    let turn = Setpoint { heading_rad: 90f64.to_radians(), speed_mps: u };
    for _ in 0..30 {
        s = integrate(&p, &s, c.update(&s, &turn), CONTROL_DT_S);
    }
    assert!(s.r > 0.1);
    let latched = s.psi;
    let mut sp = c.fail_safe_setpoint(&s, Some(&turn), 1);
    for decision in 2..=40u32 {
        for _ in 0..10 {
            s = integrate(&p, &s, c.update(&s, &sp), CONTROL_DT_S);
        }
        sp = c.fail_safe_setpoint(&s, Some(&sp), decision);
    }
    assert_eq!(sp.heading_rad, latched);
    assert!(wrap_angle(s.psi - latched).abs() < 1e-3, "psi {} latched {latched}", s.psi);
    assert!((s.u - 0.5 * u).abs() < 1e-2, "u {}", s.u);
    assert!(s.psi < 90f64.to_radians() - 0.5, "kept turning: {}", s.psi);
}

// ---- configuration ----

#[test]
fn default_equals_file() {
    let cfg = ControllerConfig::load(&root().join("config/control.toml")).unwrap();
    assert_eq!(cfg, ControllerConfig::default());
    assert_eq!(uuv_control::DEFAULT_CONTROL_PATH, "config/control.toml");
}

#[test]
fn unknown_key_and_bad_values_are_errors_naming_the_field() {
    let e = ControllerConfig::from_toml_str("heading_gain = 1.0\n", "c.toml").unwrap_err();
    assert!(matches!(e, ControlError::Parse { .. }));
    let msg = e.to_string();
    assert!(msg.contains("c.toml") && msg.contains("heading_gain"), "{msg}");
    for (text, field) in [
        ("heading_gain_per_s = nan", "heading_gain_per_s"),
        ("yaw_rate_gain_per_s = 12.0", "yaw_rate_gain_per_s"),
        ("turn_rate_fraction = 1.5", "turn_rate_fraction"),
        ("speed_integral_gain_per_s2 = -1.0", "speed_integral_gain_per_s2"),
    ] {
        let e = ControllerConfig::from_toml_str(text, "c.toml").unwrap_err();
        match &e {
            ControlError::Invalid { field: f, .. } => assert_eq!(*f, field),
            other => panic!("{text}: {other}"),
        }
        assert!(e.to_string().contains("c.toml"));
    }
    let e = ControllerConfig::from_toml_str("speed_gain_per_s = \"fast\"", "c.toml").unwrap_err();
    assert!(e.to_string().contains("speed_gain_per_s"), "{e}");
    let e = ControllerConfig::load(Path::new("/nonexistent/control.toml")).unwrap_err();
    assert!(e.to_string().contains("/nonexistent/control.toml"));
    // a partial file takes defaults for the rest
    let cfg = ControllerConfig::from_toml_str("heading_gain_per_s = 0.4", "c.toml").unwrap();
    assert_eq!(cfg.heading_gain_per_s, 0.4);
    assert_eq!(cfg.yaw_rate_gain_per_s, ControllerConfig::default().yaw_rate_gain_per_s);
}

#[test]
fn wrap_angle_maps_into_minus_pi_pi() {
    use std::f64::consts::PI;
    assert_eq!(wrap_angle(0.0), 0.0);
    assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
    assert!((wrap_angle(2.0 * PI + 0.1) - 0.1).abs() < 1e-12);
    assert!((wrap_angle(-2.0 * PI - 0.1) + 0.1).abs() < 1e-12);
}

#[test]
fn a_30_deg_command_clears_a_25_m_obstacle_first_seen_120_m_ahead() {
    // Cruise north at 8 kn; the sonar sees the obstacle's near side 120 m ahead at t = 0;
    // the policy's command lands one decision period later (t = 1 s): heading +30 deg.
    // The vehicle centre must pass the obstacle (x in [120, 145] m) at least half the
    // square's diagonal plus the hull radius to the side of its centre line.
    let p = npsauv();
    let u = p.cruise_speed_mps;
    let mut c = HeadingSpeedController::new(&ControllerConfig::default(), &p);
    let mut s = State { u, ..State::default() };
    let mut sp = Setpoint { heading_rad: 0.0, speed_mps: u };
    let required = 12.5 * 2f64.sqrt() + p.hull_radius_m;
    let mut y_at_120 = None;
    for tick in 0..400 {
        if tick == 10 {
            sp.heading_rad = s.psi + 30f64.to_radians();
        }
        s = integrate(&p, &s, c.update(&s, &sp), CONTROL_DT_S);
        if s.x >= 120.0 && y_at_120.is_none() {
            y_at_120 = Some(s.y);
        }
    }
    let y = y_at_120.unwrap();
    assert!(y > required, "lateral offset {y} at x = 120 m, need {required}");
    let doc = std::fs::read_to_string(root().join("docs/vehicle-model.md")).unwrap();
    let written = format!("{y:.1} m");
    assert!(doc.contains(&written), "doc lacks the simulated offset {written}");
}

/// Flies with a constant yaw-moment disturbance added to the controller's output.
fn fly_disturbed(cfg: &ControllerConfig, p: &VehicleParams, bias_nm: f64, seconds: f64) -> State {
    let mut c = HeadingSpeedController::new(cfg, p);
    let u = p.cruise_speed_mps;
    let sp = Setpoint { heading_rad: 0.0, speed_mps: u };
    let mut s = State { u, ..State::default() };
    for _ in 0..(seconds / CONTROL_DT_S).round() as usize {
        let mut th = c.update(&s, &sp);
        th.tau_r += bias_nm;
        s = integrate(p, &s, th, CONTROL_DT_S);
    }
    s
}

#[test]
fn the_heading_integral_removes_a_constant_disturbance() {
    let p = npsauv();
    let bias = 300.0;
    let no_integral =
        ControllerConfig { heading_integral_gain_per_s2: 0.0, ..ControllerConfig::default() };
    // proportional only: a standing error of about bias / (det/m22 k_r k_psi) = 0.83 deg
    let s = fly_disturbed(&no_integral, &p, bias, 200.0);
    let det = p.m22 * p.m33 - p.m23 * p.m23;
    let expected = -bias / (det / p.m22 * 2.0 * 0.5);
    assert!(
        (wrap_angle(-s.psi) - expected).abs() < 0.05 * expected.abs(),
        "{} vs {expected}",
        -s.psi
    );
    // with the integral the error goes
    let s = fly_disturbed(&ControllerConfig::default(), &p, bias, 400.0);
    assert!(s.psi.abs() < 0.02 * expected.abs(), "residual {}", s.psi);
}
