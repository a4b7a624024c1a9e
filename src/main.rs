//! The `lumifit` command: everything is in [`lumifit::cli`].

fn main() {
    lumifit::cli::main();
}
