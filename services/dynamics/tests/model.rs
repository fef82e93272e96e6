//! The model, the integrator and the presets, checked against closed-form answers, a fine
//! reference solution, the published coefficients and the numbers in docs/vehicle-model.md.

use std::path::{Path, PathBuf};

use nalgebra::Matrix2;
use uuv_dynamics::{
    DynamicsError, State, Thrust, VehicleParams, derivatives, integrate, rk4_step, substep_count,
};

fn root() -> PathBuf {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).to_path_buf()
}

fn npsauv() -> VehicleParams {
    VehicleParams::load(&root().join("config/vehicles/npsauv.toml")).unwrap()
}

fn cybership2() -> VehicleParams {
    VehicleParams::load(&root().join("config/vehicles/cybership2.toml")).unwrap()
}

fn doc() -> String {
    std::fs::read_to_string(root().join("docs/vehicle-model.md")).unwrap()
}

/// NPS AUV II from the non-dimensional coefficients of MSS `npsauv.m` (Healey & Lienard
/// 1993) by the derivation of docs/vehicle-model.md. Returns (params, Healey's linear
/// sway-yaw matrices) so both the preset and the "literal" variant can be checked.
struct NpsDerivation {
    m11: f64,
    m22: f64,
    m23: f64,
    m33: f64,
    d11: f64,
    /// Healey's total linear derivatives at U, dimensional: Y_v U, Y_r U, N_v U, N_r U.
    yv: f64,
    yr: f64,
    nv: f64,
    nr: f64,
    m: f64,
    u: f64,
    tau_r_max: f64,
}

fn nps_derivation() -> NpsDerivation {
    let (rho, l, u) = (1000.0_f64, 5.3_f64, 4.115_f64);
    let r2 = rho / 2.0 * l.powi(2);
    let r3 = rho / 2.0 * l.powi(3);
    let r4 = rho / 2.0 * l.powi(4);
    let r5 = rho / 2.0 * l.powi(5);
    let (m, iz) = (5454.54, 13587.0);
    let (xudot, yvdot, yrdot, nrdot) = (-7.6e-3, -5.5e-2, 1.2e-3, -3.4e-3);
    let (yv, yr, nv, nr, ndr, cd0) = (-1.0e-1, 3.0e-2, -7.4e-3, -1.6e-2, -1.3e-2_f64, 0.00385);
    NpsDerivation {
        m11: m - r3 * xudot,
        m22: m - r3 * yvdot,
        m23: -r4 * yrdot,
        m33: iz - r5 * nrdot,
        d11: r2 * cd0 * u,
        yv: r2 * yv * u,
        yr: r3 * yr * u,
        nv: r3 * nv * u,
        nr: r4 * nr * u,
        m,
        u,
        tau_r_max: ndr.abs() * r3 * u * u * 20.0_f64.to_radians(),
    }
}

fn assert_rel(name: &str, got: f64, want: f64, tol: f64) {
    let err = (got - want).abs() / want.abs().max(1e-12);
    assert!(err <= tol, "{name}: got {got}, want {want} (rel err {err:.2e} > {tol:.0e})");
}

/// Eigenvalues of the exact linear sway-yaw system at speed `u`, sorted by real part.
fn eigenvalues(p: &VehicleParams, u: f64) -> [(f64, f64); 2] {
    let (f, _) = p.sway_yaw_system(u);
    let m = Matrix2::new(f[0][0], f[0][1], f[1][0], f[1][1]);
    let ev = m.complex_eigenvalues();
    let mut out = [(ev[0].re, ev[0].im), (ev[1].re, ev[1].im)];
    out.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
    out
}

fn fmt_eig(e: (f64, f64)) -> String {
    if e.1.abs() < 1e-9 {
        format!("{:.4}", e.0)
    } else {
        format!("{:.4} ± {:.4}i", e.0, e.1.abs())
    }
}

#[test]
fn both_presets_load_and_validate() {
    let n = npsauv();
    assert_eq!(n.length_m, 5.3);
    assert_eq!(n.cruise_speed_mps, 4.115);
    assert_eq!(n.integration_step_s, 0.01);
    assert_eq!(n.hull_radius_m, n.length_m / 2.0);
    let c = cybership2();
    assert_eq!(c.length_m, 1.255);
    assert_eq!(c.hull_radius_m, c.length_m / 2.0);
    // cruise within the thrust limit, with margin for the default
    assert!(n.d11 * n.cruise_speed_mps < 0.7 * n.tau_u_max_n);
    assert!(c.d11 * c.cruise_speed_mps < c.tau_u_max_n);
}

#[test]
fn npsauv_preset_matches_derivation() {
    let d = nps_derivation();
    let p = npsauv();
    let tol = 2e-6;
    assert_rel("m11", p.m11, d.m11, tol);
    assert_rel("m22", p.m22, d.m22, tol);
    assert_rel("m23", p.m23, d.m23, tol);
    assert_rel("m33", p.m33, d.m33, tol);
    assert_rel("d11", p.d11, d.d11, tol);
    // eq. 4: c23 = m11, c32 = m22 - m11
    assert_rel("c23", p.c23, d.m11, tol);
    assert_rel("c32", p.c32, d.m22 - d.m11, tol);
    // eq. 2 at u = U reproduces Healey's total linear derivatives:
    // A = -d22 v + (d23 - U c23) r = Y_v v + (Y_r - m U) r ; B = (d32 - U c32) v - d33 r = N_v v + N_r r
    assert_rel("d22", -p.d22, d.yv, tol);
    assert_rel("d23 - U c23", p.d23 - d.u * p.c23, d.yr - d.m * d.u, tol);
    assert_rel("d32 - U c32", p.d32 - d.u * p.c32, d.nv, 1e-5);
    assert_rel("d33", -p.d33, d.nr, tol);
    // the moment limit is the rudder moment at 8 kn with the rudder at 20 deg
    assert_rel("tau_r_max_nm", p.tau_r_max_nm, d.tau_r_max, 1e-3);
    // 8 kn needs 915.6 N of thrust, within the 1400 N limit
    assert_rel("cruise thrust", p.d11 * p.cruise_speed_mps, 915.63, 1e-4);
}

#[test]
fn cybership2_preset_matches_derivation() {
    // Skjetne, Smogeli & Fossen (2004): mass matrix and linear damping
    let (m, iz, xg) = (23.8, 1.76, 0.046);
    let (xudot, yvdot, yrdot, nrdot) = (-2.0, -10.0, 0.0, -1.0);
    let (xu, yv, yr, nv, nr) = (-0.72253, -0.88965, -7.250, 0.03130, -1.900);
    let p = cybership2();
    let u = p.cruise_speed_mps;
    let tol = 1e-9;
    assert_rel("m11", p.m11, m - xudot, tol);
    assert_rel("m22", p.m22, m - yvdot, tol);
    assert_rel("m23", p.m23, m * xg - yrdot, tol);
    assert_rel("m33", p.m33, iz - nrdot, tol);
    assert_rel("d11", p.d11, -xu, tol);
    assert_rel("d22", p.d22, -yv, tol);
    assert_rel("d23", p.d23, yr, tol);
    assert_rel("d32", p.d32, nv, 1e-3);
    assert_rel("d33", p.d33, -nr + (m * xg - yrdot) * u, tol);
    assert_rel("c23", p.c23, m - xudot, tol);
    assert_rel("c32", p.c32, (m - yvdot) - (m - xudot), tol);
}

#[test]
fn open_loop_eigenvalues_at_cruise_match_the_doc() {
    let text = doc();
    let n = npsauv();
    let ev = eigenvalues(&n, n.cruise_speed_mps);
    // derived properly, the NPS AUV is straight-line stable at 8 kn (both real, negative)
    assert!(ev[0].1 == 0.0 && ev[1].1 == 0.0, "{ev:?}");
    assert!(ev[1].0 < 0.0, "{ev:?}");
    assert_rel("nps lambda1", ev[0].0, -1.4920, 1e-4);
    assert_rel("nps lambda2", ev[1].0, -0.4077, 1e-3);
    assert!(n.sway_yaw_is_stable(n.cruise_speed_mps));
    for e in ev {
        assert!(text.contains(&fmt_eig(e)), "doc lacks NPS eigenvalue {}", fmt_eig(e));
    }
    // CyberShip II with linear damping only: a saddle (one real positive eigenvalue)
    let c = cybership2();
    let ev = eigenvalues(&c, c.cruise_speed_mps);
    assert!(ev[0].0 < 0.0 && ev[1].0 > 0.0 && ev[1].1 == 0.0, "{ev:?}");
    assert!(!c.sway_yaw_is_stable(c.cruise_speed_mps));
    for e in ev {
        assert!(text.contains(&fmt_eig(e)), "doc lacks CS2 eigenvalue {}", fmt_eig(e));
    }
}

#[test]
fn literal_eq3_4_with_total_derivatives_is_unstable_and_documented() {
    // The rough derivation: Healey's total derivatives put straight into D of eq. 3 *and* the
    // added-mass terms of eq. 4 on top counts the Munk moment twice -> a positive eigenvalue.
    let d = nps_derivation();
    let mut p = npsauv();
    p.d22 = -d.yv;
    p.d23 = d.yr; // eq. 2's +d23 r with d23 = Y_r U
    p.d32 = d.nv;
    p.d33 = -d.nr;
    p.c23 = d.m11; // eq. 4: rigid-body m plus added mass -X_udot
    p.c32 = d.m22 - d.m11;
    let ev = eigenvalues(&p, d.u);
    assert!(ev[1].0 > 0.0, "expected an unstable eigenvalue, got {ev:?}");
    assert!(doc().contains(&fmt_eig(ev[1])), "doc lacks {}", fmt_eig(ev[1]));
}

#[test]
fn steady_surge_speed_equals_tau_u_over_d11() {
    for p in [npsauv(), cybership2()] {
        for tau_u in [0.3 * p.tau_u_max_n, p.d11 * p.cruise_speed_mps] {
            let s = integrate(&p, &State::default(), Thrust { tau_u, tau_r: 0.0 }, 700.0);
            assert_rel(&format!("{} u", p.name), s.u, tau_u / p.d11, 1e-5);
            assert_eq!(s.v, 0.0);
            assert_eq!(s.r, 0.0);
            assert_eq!(s.y, 0.0);
        }
    }
    // exponential approach: u(t) = U (1 - exp(-d11 t / m11))
    let p = npsauv();
    let tau_u = 900.0;
    let t = p.m11 / p.d11; // one time constant
    let s = integrate(&p, &State::default(), Thrust { tau_u, tau_r: 0.0 }, t);
    assert_rel("u(tau)", s.u, tau_u / p.d11 * (1.0 - (-1.0f64).exp()), 1e-8);
}

#[test]
fn derivatives_follow_equation_1_and_2() {
    let p = npsauv();
    let s = State { x: 1.0, y: 2.0, psi: 0.3, u: 3.0, v: 0.2, r: -0.05 };
    let t = Thrust { tau_u: 100.0, tau_r: 500.0 };
    let d = derivatives(&p, &s, t);
    let a = -p.d22 * s.v + (p.d23 - s.u * p.c23) * s.r;
    let b = (p.d32 - s.u * p.c32) * s.v - p.d33 * s.r + t.tau_r;
    let det = p.m22 * p.m33 - p.m23 * p.m23;
    assert_eq!(d.x, s.u * s.psi.cos() - s.v * s.psi.sin());
    assert_eq!(d.y, s.u * s.psi.sin() + s.v * s.psi.cos());
    assert_eq!(d.psi, s.r);
    assert_rel("u'", d.u, (-p.d11 * s.u + t.tau_u) / p.m11, 1e-14);
    assert_rel("v'", d.v, (a * p.m33 - b * p.m23) / det, 1e-12);
    assert_rel("r'", d.r, (b * p.m22 - a * p.m23) / det, 1e-12);
    // (v', r') solves the inertia system [m22 m23; m23 m33] (v', r') = (A, B)
    assert_rel("row A", p.m22 * d.v + p.m23 * d.r, a, 1e-10);
    assert_rel("row B", p.m23 * d.v + p.m33 * d.r, b, 1e-10);
}

fn run_fixed(p: &VehicleParams, s0: State, t: Thrust, total: f64, h: f64) -> State {
    let n = (total / h).round() as usize;
    let mut s = s0;
    for _ in 0..n {
        s = rk4_step(p, &s, t, h);
    }
    s
}

fn err(a: &State, b: &State) -> f64 {
    [a.x - b.x, a.y - b.y, a.psi - b.psi, a.u - b.u, a.v - b.v, a.r - b.r]
        .iter()
        .map(|e| e * e)
        .sum::<f64>()
        .sqrt()
}

#[test]
fn rk4_error_falls_16x_when_the_step_halves() {
    // A hard turn from cruise: nonlinear kinematics, coupled sway-yaw transient.
    // Steps well inside each vehicle's RK4 stability region (the CyberShip's sway-yaw
    // time constants are ~10x shorter than the NPS AUV's).
    for (p, h, total) in [(npsauv(), 0.4, 20.0), (cybership2(), 0.05, 5.0)] {
        let s0 = State { u: p.cruise_speed_mps, v: 0.0, ..State::default() };
        let t = Thrust { tau_u: p.tau_u_max_n, tau_r: p.tau_r_max_nm };
        let reference = run_fixed(&p, s0, t, total, h / 256.0);
        let e1 = err(&run_fixed(&p, s0, t, total, h), &reference);
        let e2 = err(&run_fixed(&p, s0, t, total, h / 2.0), &reference);
        let ratio = e1 / e2;
        assert!(
            (12.0..=20.0).contains(&ratio),
            "{}: e(h)={e1:e} e(h/2)={e2:e} ratio={ratio}",
            p.name
        );
    }
}

#[test]
fn integrate_uses_equal_substeps_of_at_most_the_preset_step() {
    let p = npsauv();
    assert_eq!(substep_count(&p, 0.1), 10);
    assert_eq!(substep_count(&p, 1.0), 100);
    assert_eq!(substep_count(&p, 0.015), 2);
    assert_eq!(substep_count(&p, 0.0), 0);
    assert_eq!(substep_count(&p, f64::NAN), 0);
    let s0 = State { u: 4.0, r: 0.1, ..State::default() };
    let t = Thrust { tau_u: 1000.0, tau_r: 2000.0 };
    let by_hand = run_fixed(&p, s0, t, 0.1, 0.01);
    assert_eq!(integrate(&p, &s0, t, 0.1), by_hand);
    assert_eq!(integrate(&p, &s0, t, -1.0), s0);
}

#[test]
fn thrust_is_saturated_and_nan_is_zero() {
    let p = npsauv();
    let over = Thrust { tau_u: 1e9, tau_r: -1e9 };
    assert_eq!(p.saturate(over), Thrust { tau_u: p.tau_u_max_n, tau_r: -p.tau_r_max_nm });
    let nan = Thrust { tau_u: f64::NAN, tau_r: 10.0 };
    assert_eq!(p.saturate(nan), Thrust { tau_u: 0.0, tau_r: 10.0 });
    let s0 = State { u: 2.0, ..State::default() };
    assert_eq!(rk4_step(&p, &s0, over, 0.01), rk4_step(&p, &s0, p.saturate(over), 0.01));
    let s = integrate(&p, &s0, Thrust { tau_u: f64::NAN, tau_r: f64::NAN }, 1.0);
    assert!(s.is_finite());
}

/// Constant-moment turn from straight cruise: returns (radius from speed / yaw rate, radius
/// from the swept circle's extent) after the transient.
fn turning_radius(p: &VehicleParams, tau_r: f64) -> (f64, f64) {
    let tau_u = p.d11 * p.cruise_speed_mps;
    let t = Thrust { tau_u, tau_r };
    let mut s = State { u: p.cruise_speed_mps, ..State::default() };
    s = integrate(p, &s, t, 60.0);
    let (mut xmin, mut xmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for _ in 0..600 {
        s = integrate(p, &s, t, 0.1);
        xmin = xmin.min(s.x);
        xmax = xmax.max(s.x);
    }
    let speed = (s.u * s.u + s.v * s.v).sqrt();
    (speed / s.r.abs(), (xmax - xmin) / 2.0)
}

#[test]
fn minimum_turning_radius_at_8_kn_matches_the_doc() {
    let p = npsauv();
    let (r_kin, r_geo) = turning_radius(&p, p.tau_r_max_nm);
    assert_rel("radius (geometric vs kinematic)", r_geo, r_kin, 1e-3);
    // steady-state closed form agrees
    let r_ss = p.steady_turn_rate(p.cruise_speed_mps, p.tau_r_max_nm).unwrap();
    let s = integrate(
        &p,
        &State { u: p.cruise_speed_mps, ..State::default() },
        Thrust { tau_u: p.d11 * p.cruise_speed_mps, tau_r: p.tau_r_max_nm },
        120.0,
    );
    assert_rel("steady yaw rate", s.r, r_ss, 1e-6);
    let text = doc();
    let written = format!("{r_kin:.1} m");
    assert!(text.contains(&written), "doc lacks the turning radius {written}");
    // symmetric to port
    let (r_port, _) = turning_radius(&p, -p.tau_r_max_nm);
    assert_rel("port radius", r_port, r_kin, 1e-9);
    // tight enough: well under the 120 m sonar range (geometry in the doc)
    assert!(r_kin < 20.0, "{r_kin}");
    // CyberShip II is open-loop unstable: its steady turn at the moment limit is an unstable
    // equilibrium (held by the controller, see uuv-control's tests), needing counter-moment.
    let c = cybership2();
    let r_cs2 = c.steady_turn_rate(c.cruise_speed_mps, c.tau_r_max_nm).unwrap();
    assert!(r_cs2 < 0.0, "{r_cs2}");
    let written = format!("{:.1} m", c.cruise_speed_mps / r_cs2.abs());
    assert!(text.contains(&written), "doc lacks the CS2 equilibrium turning radius {written}");
}

#[test]
fn a_full_moment_turn_clears_a_25_m_obstacle_seen_120_m_ahead() {
    // Obstacle: 25 m square centred 120 + 12.5 m ahead, any rotation -> circumscribed circle
    // of radius 12.5 sqrt(2). The vehicle (circle of hull_radius_m) reacts after one decision
    // period (1 s) with a constant full moment, then holds the heading reached after 10 s.
    let p = npsauv();
    let centre_x = 120.0 + 12.5;
    let clear = 12.5 * 2f64.sqrt() + p.hull_radius_m;
    let tau_u = p.d11 * p.cruise_speed_mps;
    let mut s = State { u: p.cruise_speed_mps, ..State::default() };
    s = integrate(&p, &s, Thrust { tau_u, tau_r: 0.0 }, 1.0);
    let mut min_dist = f64::INFINITY;
    let mut t = 1.0;
    while s.x < centre_x + 20.0 && t < 100.0 {
        let tau_r = if t < 3.0 { p.tau_r_max_nm } else { 0.0 };
        s = integrate(&p, &s, Thrust { tau_u, tau_r }, 0.1);
        t += 0.1;
        min_dist = min_dist.min(((s.x - centre_x).powi(2) + s.y.powi(2)).sqrt());
    }
    assert!(min_dist > clear, "min distance {min_dist} <= {clear}");
}

// ---- bad input ----

fn preset_text() -> String {
    std::fs::read_to_string(root().join("config/vehicles/npsauv.toml")).unwrap()
}

#[test]
fn unknown_key_is_an_error_naming_file_and_key() {
    let text = format!("{}\nm44 = 1.0\n", preset_text());
    let e = VehicleParams::from_toml_str(&text, "bad.toml").unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, DynamicsError::Parse { .. }), "{msg}");
    assert!(msg.contains("bad.toml") && msg.contains("m44"), "{msg}");
    assert!(!msg.contains('\n'), "one line: {msg}");
}

#[test]
fn missing_key_and_bad_syntax_are_errors() {
    let text = preset_text().replace("d22 = 5779.518\n", "");
    let msg = VehicleParams::from_toml_str(&text, "miss.toml").unwrap_err().to_string();
    assert!(msg.contains("miss.toml") && msg.contains("d22"), "{msg}");
    let text = preset_text().replace("d22 = 5779.518", "d22 = five");
    let msg = VehicleParams::from_toml_str(&text, "syn.toml").unwrap_err().to_string();
    assert!(msg.contains("syn.toml"), "{msg}");
}

#[test]
fn nan_and_out_of_range_values_name_the_field() {
    let cases = [
        ("d22 = 5779.518", "d22 = nan", "d22"),
        ("m33 = 20696.32", "m33 = inf", "m33"),
        ("m11 = 6020.273", "m11 = -1.0", "m11"),
        ("m23 = -473.4289", "m23 = 20000.0", "m23"),
        ("tau_r_max_nm = 5720.0", "tau_r_max_nm = 0.0", "tau_r_max_nm"),
        ("tau_u_max_n = 1400.0", "tau_u_max_n = 500.0", "cruise_speed_mps"),
        ("integration_step_s = 0.01", "integration_step_s = 0.5", "integration_step_s"),
    ];
    for (from, to, field) in cases {
        let text = preset_text().replace(from, to);
        assert_ne!(text, preset_text(), "{from}");
        let e = VehicleParams::from_toml_str(&text, "v.toml").unwrap_err();
        match &e {
            DynamicsError::Invalid { field: f, origin, .. } => {
                assert_eq!(*f, field, "{e}");
                assert_eq!(origin, "v.toml");
            }
            other => panic!("{to}: expected Invalid, got {other}"),
        }
        assert!(e.to_string().contains(field));
    }
}

#[test]
fn missing_file_names_the_path() {
    let e = VehicleParams::load(Path::new("/nonexistent/vehicle.toml")).unwrap_err();
    assert!(matches!(e, DynamicsError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/vehicle.toml"));
}
