//! The simulated world (scenario files, random learning maps, obstacle motion, collision) and
//! the forward-looking-sonar model.
//!
//! - [`scenario`]: the TOML scenario schema (`docs/scenario-format.md`), validation, and the
//!   paper's random learning maps ([`scenario::learning_map`]).
//! - [`world`]: obstacles at time t in closed form, collision / map exit / target status.
//! - [`fls`]: the 80-beam sonar of DESIGN.md, exact ray casting, optional seeded noise.
//! - [`geometry`]: the planar primitives underneath.
//!
//! ```
//! use uuv_sonar::{fls::{Sonar, SonarConfig}, scenario::learning_map, world::World};
//! let map = learning_map(30, 1);
//! let mut world = World::new(&map);
//! world.set_time(0.0);
//! let status = world.status(map.start.x_m, map.start.y_m, 2.7);
//! assert!(!status.collision && !status.out_of_map);
//! let sonar = Sonar::new(SonarConfig::default(), 0);
//! let pose = shared_types::Pose { x_m: 100.0, y_m: 400.0, psi_rad: 0.0 };
//! let mut ranges = [0.0f32; shared_types::BEAM_COUNT];
//! sonar.scan(&world, pose, 0, &mut ranges);
//! assert!(ranges.iter().all(|r| (0.0..=120.0).contains(r)));
//! ```
#![warn(missing_docs)]

pub mod fls;
pub mod geometry;
pub mod scenario;
pub mod world;

pub use fls::{Sonar, SonarConfig};
pub use scenario::{Scenario, ScenarioError, dynamic_map, learning_map, rotated_map};
pub use world::{Status, World};
