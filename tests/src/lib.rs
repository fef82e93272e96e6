//! Helpers for the end-to-end tests in `tests/tests/` that spawn the real process set.
