//! The `larc` command: visual location awareness for mobile robots. One module per subcommand
//! in [`commands`]; the work is in the library crates (`larc-io`, `larc-kernels`,
//! `larc-runner`, `larc-report`, `larc-zenoh`).

mod commands;

fn main() -> std::process::ExitCode {
    commands::main()
}
