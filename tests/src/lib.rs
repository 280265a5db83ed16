//! Cross-component tests live in the test targets of this crate; this
//! library holds what several of them share beyond `zenoh_harness.rs`.

pub mod netns;
pub mod proxy;
