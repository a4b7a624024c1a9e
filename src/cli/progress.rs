//! Progress bars on the terminal (indicatif); none with `--quiet`, and indicatif hides them
//! by itself when stderr is not a terminal.

use indicatif::{ProgressBar, ProgressStyle};

use crate::progress::{Bar, Progress, Quiet};

/// The command line's [`Progress`].
pub struct Bars {
    quiet: bool,
}

impl Bars {
    pub fn new(quiet: bool) -> Bars {
        Bars { quiet }
    }
}

struct Drawn(ProgressBar);

impl Bar for Drawn {
    fn inc(&self, steps: u64) {
        self.0.inc(steps);
    }
    fn set_position(&self, done: u64) {
        self.0.set_position(done);
    }
    fn set_message(&self, message: String) {
        self.0.set_message(message);
    }
    fn finish_and_clear(&self) {
        self.0.finish_and_clear();
    }
}

impl Progress for Bars {
    fn bar(&self, len: u64, stage: &str) -> Box<dyn Bar> {
        if self.quiet {
            return Quiet.bar(len, stage);
        }
        let bar = ProgressBar::new(len);
        bar.set_style(
            ProgressStyle::with_template(
                "{msg:>12} [{bar:40}] {pos}/{len} {elapsed_precise} eta {eta}",
            )
            .expect("static template")
            .progress_chars("=> "),
        );
        bar.set_message(stage.to_string());
        Box::new(Drawn(bar))
    }

    fn spinner(&self, stage: &str) -> Box<dyn Bar> {
        if self.quiet {
            return Quiet.spinner(stage);
        }
        let bar = ProgressBar::new_spinner();
        bar.set_style(
            ProgressStyle::with_template("{spinner} {prefix:>12} {msg} {elapsed_precise}")
                .expect("static template"),
        );
        bar.set_prefix(stage.to_string());
        bar.enable_steady_tick(std::time::Duration::from_millis(120));
        Box::new(Drawn(bar))
    }
}
