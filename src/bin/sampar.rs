//! The command line as a binary of this package: `sampar-cli`'s `main`, so that the
//! integration tests run the real binary (signals, exit status, an address-space limit on the
//! whole process) through `CARGO_BIN_EXE_sampar`, which cargo provides only for binaries of the
//! package that owns the tests.

fn main() {
    sampar_cli::signals::install();
    std::process::exit(sampar_cli::main_with_args(std::env::args_os()));
}
