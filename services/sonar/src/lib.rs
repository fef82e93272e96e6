//! The simulated world (scenario files, random learning maps, obstacle motion, collision) and
//! the forward-looking-sonar model.
