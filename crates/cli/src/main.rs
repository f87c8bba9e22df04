//! `sampar-cli`: render volumes to OpenEXR. Prints any error and exits with status 2.

fn main() {
    // First, before any thread starts: an interrupted write leaves no temporary file.
    sampar_cli::signals::install();
    std::process::exit(sampar_cli::main_with_args(std::env::args_os()));
}
