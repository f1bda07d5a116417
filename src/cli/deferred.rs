//! A subcommand's arguments, defined only when that subcommand is the one parsed.
//!
//! clap's derive builds every subcommand's arguments before it parses any: for `gyrocal fit`
//! that is `serve`'s forty flags with their environment variables and help texts too, 0.28-0.35
//! ms of a 5.7 ms run (BENCHMARKS.md, "Helper threads placed on the idle core"). clap's
//! `Command::defer` runs a subcommand's definition when that subcommand is built, which is
//! when it is parsed or its help is shown; this wrapper gives the derive that.

use clap::{ArgMatches, Args, Command, FromArgMatches};

/// `T`'s arguments, added to its subcommand when clap builds that subcommand.
#[derive(Debug)]
pub struct Deferred<T>(pub T);

impl<T: FromArgMatches> FromArgMatches for Deferred<T> {
    fn from_arg_matches(matches: &ArgMatches) -> Result<Self, clap::Error> {
        T::from_arg_matches(matches).map(Deferred)
    }

    fn from_arg_matches_mut(matches: &mut ArgMatches) -> Result<Self, clap::Error> {
        T::from_arg_matches_mut(matches).map(Deferred)
    }

    fn update_from_arg_matches(&mut self, matches: &ArgMatches) -> Result<(), clap::Error> {
        self.0.update_from_arg_matches(matches)
    }

    fn update_from_arg_matches_mut(&mut self, matches: &mut ArgMatches) -> Result<(), clap::Error> {
        self.0.update_from_arg_matches_mut(matches)
    }
}

impl<T: Args> Args for Deferred<T> {
    fn augment_args(cmd: Command) -> Command {
        cmd.defer(|cmd| keeping_about(cmd, T::augment_args))
    }

    fn augment_args_for_update(cmd: Command) -> Command {
        cmd.defer(|cmd| keeping_about(cmd, T::augment_args_for_update))
    }

    fn group_id() -> Option<clap::Id> {
        T::group_id()
    }
}

/// `augment` applied to `cmd`, with the subcommand's own description kept: undeferred, the
/// derive sets it after the arguments, so a flattened group's doc comment (`fit`'s "How a
/// session file is read") never replaces it; deferred, the arguments come last.
fn keeping_about(cmd: Command, augment: fn(Command) -> Command) -> Command {
    let about = cmd.get_about().cloned();
    let long_about = cmd.get_long_about().cloned();
    let mut cmd = augment(cmd);
    if let Some(about) = about {
        cmd = cmd.about(about);
    }
    if let Some(long_about) = long_about {
        cmd = cmd.long_about(long_about);
    }
    cmd
}

#[cfg(test)]
mod tests {
    use crate::cli::Cli;
    use clap::CommandFactory;

    #[test]
    fn every_subcommand_is_well_formed_and_parses_with_its_arguments_deferred() {
        // Builds every deferred subcommand and runs clap's own consistency checks on it.
        Cli::command().debug_assert();
        let cli = <Cli as clap::Parser>::try_parse_from(["gyrocal", "fit", "session.csv"]).unwrap();
        assert!(matches!(cli.command, crate::cli::Command::Fit(_)));
        let help = Cli::command()
            .find_subcommand_mut("serve")
            .expect("serve")
            .render_long_help()
            .to_string();
        assert!(help.contains("--database-wait"), "{help}");
        let fit = Cli::command()
            .find_subcommand_mut("fit")
            .expect("fit")
            .render_help()
            .to_string();
        assert!(
            fit.starts_with("Fit the two-stage calibration to a session and print it"),
            "{fit}"
        );
        assert!(
            <Cli as clap::Parser>::try_parse_from(["gyrocal", "fit", "--no-such-flag", "x"])
                .is_err()
        );
    }
}
