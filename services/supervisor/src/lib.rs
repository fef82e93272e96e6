//! The supervisor: starts the process set, drives the cycle clock, enforces deadlines,
//! restarts failed children and records the run.
