//! The paper's 3-DOF vehicle model (equations 1-4), a fixed-step RK4 integrator with actuator
//! saturation, and vehicle presets loaded from TOML (`config/vehicles/`).
