//! `sampar-cli`: render volumes to OpenEXR. Prints any error and exits with status 2.

fn main() {
    std::process::exit(sampar_cli::main_with_args(std::env::args_os()));
}
