//! Progress bars for long stages; silent when `quiet` (and when stderr is not a terminal,
//! indicatif hides them by itself).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` steps labelled `stage`, or a hidden one.
pub fn bar(quiet: bool, len: u64, stage: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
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
    bar
}

/// A spinner for stages whose length is unknown; `set_message` tells what it does.
pub fn spinner(quiet: bool, stage: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new_spinner();
    bar.set_style(
        ProgressStyle::with_template("{spinner} {prefix:>12} {msg} {elapsed_precise}")
            .expect("static template"),
    );
    bar.set_prefix(stage.to_string());
    bar.enable_steady_tick(std::time::Duration::from_millis(120));
    bar
}
