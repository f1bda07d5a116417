use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = gyrocal::cli::Cli::parse();
    match gyrocal::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("gyrocal: {error}");
            error.exit_code()
        }
    }
}
