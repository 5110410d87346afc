//! End-to-end tests that spawn the real binaries (launch, learner, actor) live under this
//! package's `tests/`; this library will hold their shared harness (unique shared-memory
//! prefixes, temporary run directories, clean-up).
