//! The physical-limit analysis on designed collisions: an obstacle that rams the vehicle from
//! behind was never seen, a block the vehicle drives into after seeing it from 120 m was
//! avoidable, a wide wall closing head-on at 25 m/s was seen too late; and the tracked
//! expert plans with the tracker's velocity, not the true one.

use std::path::Path;

use uuv_control::ControllerConfig;
use uuv_dynamics::VehicleParams;
use uuv_inference::policy::StraightToTarget;
use uuv_lab::eval::{self, EvalCase};
use uuv_lab::expert::{Expert, ExpertConfig, Perception};
use uuv_lab::foresight::{Foresight, analyse_collision};
use uuv_lab::mission::{
    MissionPolicy, MissionSetup, Outcome, SensorOnly, run_mission, run_mission_with_hook,
};
use uuv_sonar::fls::SonarConfig;
use uuv_sonar::scenario::Scenario;

const ROOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/..");

/// A 1200 m x 800 m map, start at (100, 400) heading north at 4.1 m/s, target at (700, 400),
/// with the given `[[obstacles]]` tables.
fn setup(obstacles: &str) -> MissionSetup {
    let text = format!(
        "name = \"designed\"\ntime_limit_s = 300.0\n\
         [start]\nx_m = 100.0\ny_m = 400.0\nheading_deg = 0.0\nspeed_mps = 4.1\n\
         [target]\nx_m = 700.0\ny_m = 400.0\nradius_m = 10.0\n{obstacles}"
    );
    let scenario = Scenario::from_toml_str(&text, "designed").expect("designed scenario");
    let vehicle = VehicleParams::load(&Path::new(ROOT).join(uuv_dynamics::DEFAULT_VEHICLE_PATH))
        .expect("vehicle preset");
    let control = ControllerConfig::load(&Path::new(ROOT).join(uuv_control::DEFAULT_CONTROL_PATH))
        .expect("controller config");
    MissionSetup { scenario, vehicle, control, sonar: SonarConfig::default(), sonar_seed: 0 }
}

fn straight() -> Box<dyn MissionPolicy> {
    Box::new(SensorOnly(StraightToTarget::new(4.1, std::f32::consts::FRAC_PI_4)))
}

#[test]
fn an_obstacle_ramming_from_behind_was_never_seen() {
    let s = setup(
        "[[obstacles]]\nshape = \"rectangle\"\ncenter = [40.0, 400.0]\nsize = [20.0, 20.0]\n\
         velocity = [8.0, 0.0]\n",
    );
    let r = run_mission(&s, straight().as_mut());
    assert_eq!(r.outcome, Outcome::Collision);
    let a = analyse_collision(&s, &r, &straight).expect("a collision");
    assert_eq!(a.foresight, Foresight::Unseen, "{a:?}");
    assert_eq!((a.seen_decisions, a.first_seen_s, a.oracle_outcome.as_deref()), (0, None, None));
    assert_eq!(a.last_seen_s, None);
    assert_eq!(a.obstacle, 0);
    assert!(a.bearing_at_contact_deg.abs() > 150.0, "hit from behind: {a:?}");
    assert!((a.obstacle_speed_mps - 8.0).abs() < 1e-9);
}

#[test]
fn a_block_seen_from_afar_was_avoidable_and_the_report_counts_it() {
    let s = setup(
        "[[obstacles]]\nshape = \"rectangle\"\ncenter = [300.0, 400.0]\nsize = [20.0, 20.0]\n",
    );
    let r = run_mission(&s, straight().as_mut());
    assert_eq!(r.outcome, Outcome::Collision, "straight to target drives into the block");
    let a = analyse_collision(&s, &r, &straight).expect("a collision");
    assert_eq!(a.foresight, Foresight::Avoidable, "{a:?}");
    // The front face at x = 290 enters the 120 m range at x = 170, about 17 s after the start.
    let first = a.first_seen_s.expect("seen");
    assert!((15.0..=19.0).contains(&first), "first seen at {first} s");
    assert!(a.warning_s.unwrap() > 20.0, "{a:?}");
    assert!(a.seen_decisions as f64 >= a.warning_s.unwrap() - 2.0, "seen at every decision");
    // Driving straight into it, the block stays in the swath up to the last decision.
    let last = a.last_seen_s.expect("seen");
    assert!(last > first && a.contact_s - last <= 1.5, "last seen at {last} s: {a:?}");
    assert_ne!(a.oracle_outcome.as_deref(), Some("collision"));

    // Through the evaluation: the record carries the analysis and the group counts it.
    let case = EvalCase { group: "designed".into(), scenario: s.scenario.clone(), map_seed: None };
    let runs =
        eval::run_cases(&s, &[case], &straight, false, true, &indicatif::ProgressBar::hidden());
    let rec = &runs[0].record;
    assert_eq!(rec.collision.as_ref(), Some(&a));
    let g = eval::summarize_groups(std::slice::from_ref(rec));
    let c = g[0].foresight.expect("analysed");
    assert_eq!((c.analysed, c.unseen, c.late, c.avoidable, c.moving), (1, 0, 0, 1, 0));
    assert!(eval::foresight_table(&g).contains("| designed | 0.0 % | 1 | 0 | 0 | 0 | 1 |"));
    // Without the flag nothing is analysed and the summary has no foresight counts.
    let case = EvalCase { group: "designed".into(), scenario: s.scenario.clone(), map_seed: None };
    let runs =
        eval::run_cases(&s, &[case], &straight, false, false, &indicatif::ProgressBar::hidden());
    assert!(runs[0].record.collision.is_none());
    assert!(eval::summarize_groups(&[runs[0].record.clone()])[0].foresight.is_none());
}

#[test]
fn a_wide_wall_closing_head_on_was_seen_too_late() {
    // 80 m wide, closing at 25 + 4.1 m/s: seen at 120 m, about 4 s before contact, with 40 m
    // to clear sideways.
    let s = setup(
        "[[obstacles]]\nshape = \"rectangle\"\ncenter = [420.0, 400.0]\nsize = [10.0, 80.0]\n\
         velocity = [-25.0, 0.0]\n",
    );
    let r = run_mission(&s, straight().as_mut());
    assert_eq!(r.outcome, Outcome::Collision);
    let a = analyse_collision(&s, &r, &straight).expect("a collision");
    assert_eq!(a.foresight, Foresight::Late, "{a:?}");
    assert!(a.warning_s.unwrap() <= 5.0, "{a:?}");
    assert_eq!(a.oracle_outcome.as_deref(), Some("collision"));
}

#[test]
fn no_analysis_for_a_mission_that_did_not_collide() {
    let s = setup("");
    let r = run_mission(&s, straight().as_mut());
    assert_eq!(r.outcome, Outcome::Reached);
    assert!(analyse_collision(&s, &r, &straight).is_none());
}

#[test]
fn the_tracked_expert_plans_with_estimated_velocities_of_what_the_sonar_showed() {
    // One block crossing 100 m ahead from east to west at 4 m/s, one block behind the start.
    let s = setup(
        "[[obstacles]]\nshape = \"rectangle\"\ncenter = [200.0, 480.0]\nsize = [20.0, 20.0]\n\
         velocity = [0.0, -4.0]\n\
         [[obstacles]]\nshape = \"rectangle\"\ncenter = [40.0, 300.0]\nsize = [20.0, 20.0]\n",
    );
    // The shipped tracked teacher (its planner remembers an obstacle 60 decisions: with the
    // default 10 it forgets the block while it passes beside the vehicle, out of the swath).
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/expert/tracked.toml");
    let cfg = ExpertConfig::load(&path).expect("config/expert/tracked.toml");
    assert_eq!(cfg.perception, Perception::Tracked);
    let mut expert = Expert::new(cfg, &s.vehicle, &s.control);
    let mut best_error = f64::INFINITY;
    let mut planned_max = 0;
    let mut cycles_planned = 0;
    let mut first_velocity = None;
    let mut probe = |expert: &Expert, world: &uuv_sonar::world::World| {
        let planned: Vec<_> = expert.planned_obstacles().collect();
        planned_max = planned_max.max(planned.len());
        if let Some(&(_, v)) = planned.first() {
            cycles_planned += 1;
            first_velocity.get_or_insert(v);
            let truth = world.obstacle_velocity(0);
            best_error = best_error.min((v[0] - truth[0]).hypot(v[1] - truth[1]));
        }
    };
    // Drive the mission decision by decision, inspecting the expert after each one.
    let mut wrapper = Inspect { expert: &mut expert, probe: &mut probe };
    let r = run_mission_with_hook(&s, &mut wrapper, &mut |_| {});
    assert!(cycles_planned >= 5, "the crossing block was planned around ({cycles_planned})");
    assert_eq!(planned_max, 1, "the block behind the start was never returned by a beam");
    assert!(best_error < 0.5, "tracker velocity within 0.5 m/s of the truth: {best_error}");
    assert_eq!(first_velocity, Some([0.0, 0.0]), "no velocity before a track has two hits");
    assert_ne!(r.outcome, Outcome::Collision);
}

/// Runs the expert and calls `probe` after every decision.
struct Inspect<'a, F: FnMut(&Expert, &uuv_sonar::world::World)> {
    expert: &'a mut Expert,
    probe: &'a mut F,
}

impl<F: FnMut(&Expert, &uuv_sonar::world::World) + Send> MissionPolicy for Inspect<'_, F> {
    fn kind(&self) -> shared_types::PolicyKind {
        self.expert.kind()
    }
    fn reset(&mut self) {
        self.expert.reset();
    }
    fn decide(
        &mut self,
        obs: &uuv_inference::policy::Observation<'_>,
        world: &uuv_sonar::world::World,
    ) -> uuv_inference::policy::Command {
        let c = self.expert.decide(obs, world);
        (self.probe)(self.expert, world);
        c
    }
    fn observe_state(&mut self, state: &uuv_dynamics::State) {
        self.expert.observe_state(state);
    }
}
