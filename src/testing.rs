//! Helpers for the unit tests.

/// A fresh scratch directory under the system's temp dir, removed with everything in it when
/// the guard drops, a failing test's too (the tests once left one folder per run in /tmp).
pub fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new().prefix("afford2act-unit-").tempdir().expect("a scratch directory in the temp dir")
}
