//! Progress of long stages, as the library reports it: a [`Progress`] hands out bars and
//! spinners; what they look like is the command line's business (`cli/progress.rs` draws
//! them on the terminal), and [`Quiet`] shows nothing (tests, `--quiet`).

/// Where long stages report their progress.
pub trait Progress: Sync {
    /// A bar of `len` steps labelled `stage`.
    fn bar(&self, len: u64, stage: &str) -> Box<dyn Bar>;
    /// A spinner for a stage whose length is unknown; `set_message` tells what it does.
    fn spinner(&self, stage: &str) -> Box<dyn Bar>;
}

/// One bar or spinner of a [`Progress`].
pub trait Bar: Send + Sync {
    fn inc(&self, steps: u64);
    fn set_position(&self, done: u64);
    fn set_message(&self, message: String);
    /// The stage is done: the bar goes away.
    fn finish_and_clear(&self);
}

/// Shows nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Quiet;

struct Hidden;

impl Bar for Hidden {
    fn inc(&self, _: u64) {}
    fn set_position(&self, _: u64) {}
    fn set_message(&self, _: String) {}
    fn finish_and_clear(&self) {}
}

impl Progress for Quiet {
    fn bar(&self, _: u64, _: &str) -> Box<dyn Bar> {
        Box::new(Hidden)
    }
    fn spinner(&self, _: &str) -> Box<dyn Bar> {
        Box::new(Hidden)
    }
}
