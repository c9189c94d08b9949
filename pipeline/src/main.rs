//! The `larc` command: visual location awareness for mobile robots.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
