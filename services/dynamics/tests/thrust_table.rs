//! Thrust tables: strict parsing with line/column errors, piecewise-constant integration.

use uuv_dynamics::thrust_table::{
    ThrustTableError, format_trace, parse_thrust_table, run_thrust_table,
};
use uuv_dynamics::{State, Thrust, VehicleParams, integrate};

fn npsauv() -> VehicleParams {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/vehicles/npsauv.toml");
    VehicleParams::load(std::path::Path::new(path)).unwrap()
}

#[test]
fn parses_rows_with_spaces_and_blank_lines() {
    let rows =
        parse_thrust_table(" t , tau_u , tau_r \n0, 100, -5\n\n2.5,1e3,0\n", "in.csv").unwrap();
    assert_eq!(rows.len(), 2);
    assert_eq!(rows[0].t, 0.0);
    assert_eq!(rows[0].thrust, Thrust { tau_u: 100.0, tau_r: -5.0 });
    assert_eq!(rows[1].t, 2.5);
    assert_eq!(rows[1].thrust.tau_u, 1000.0);
}

#[test]
fn errors_name_origin_line_and_column() {
    let check = |text: &str, want: &str| {
        let e = parse_thrust_table(text, "in.csv").unwrap_err();
        assert_eq!(e.to_string(), want);
        e
    };
    check("t,u,r\n", "in.csv:1: header must be `t,tau_u,tau_r`, found `t,u,r`");
    check("", "in.csv:1: header must be `t,tau_u,tau_r`, found ``");
    check("t,tau_u,tau_r\n0,1,2,3\n", "in.csv:2: expected 3 columns (t,tau_u,tau_r), found 4");
    let e = check(
        "t,tau_u,tau_r\n0,1,2\n\n1,abc,2\n",
        "in.csv:4: column `tau_u`: `abc` is not a number",
    );
    assert!(matches!(e, ThrustTableError::BadNumber { line: 4, column: "tau_u", .. }));
    check("t,tau_u,tau_r\ninf,1,2\n", "in.csv:2: column `t`: value `inf` is not finite");
    check("t,tau_u,tau_r\n0,1,nan\n", "in.csv:2: column `tau_r`: value `nan` is not finite");
    check(
        "t,tau_u,tau_r\n1,1,2\n0.5,1,2\n",
        "in.csv:3: column `t`: 0.5 is not greater than the previous row's 1",
    );
    check("t,tau_u,tau_r\n\n", "in.csv: no data rows after the header");
}

#[test]
fn each_row_holds_until_the_next() {
    let p = npsauv();
    let rows =
        parse_thrust_table("t,tau_u,tau_r\n0,900,0\n3,900,4000\n3.25,0,-4000\n10,0,0\n", "x")
            .unwrap();
    let s0 = State { u: 4.0, ..State::default() };
    let trace = run_thrust_table(&p, &rows, s0);
    assert_eq!(trace.len(), 4);
    assert_eq!(trace[0], (0.0, s0));
    let s1 = integrate(&p, &s0, Thrust { tau_u: 900.0, tau_r: 0.0 }, 3.0);
    let s2 = integrate(&p, &s1, Thrust { tau_u: 900.0, tau_r: 4000.0 }, 0.25);
    let s3 = integrate(&p, &s2, Thrust { tau_u: 0.0, tau_r: -4000.0 }, 6.75);
    assert_eq!(trace[1], (3.0, s1));
    assert_eq!(trace[2], (3.25, s2));
    assert_eq!(trace[3], (10.0, s3));
    let csv = format_trace(&trace);
    assert!(csv.starts_with("t,x,y,psi,u,v,r\n0,0,0,0,4,0,0\n"), "{csv}");
    assert_eq!(csv.lines().count(), 5);
}
