//! The CNN engine on faer (forward, backward, Adam), the model file, the policy input assembly
//! and the classical policies.
