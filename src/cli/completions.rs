//! `sar-adapt completions SHELL` and `sar-adapt man`: shell completions
//! and a man page generated from the command-line definition itself
//! (clap_complete, clap_mangen), so they cannot drift from `--help`. The
//! install bundle ships both (`cross/bundle.sh`).

use super::out::Out;
use super::{Cli, Failure, Outcome};
use clap::CommandFactory;
use std::io::Write as _;

#[derive(clap::Args, Debug)]
#[command(
    after_help = "Install, e.g.: sar-adapt completions bash > ~/.local/share/bash-completion/completions/sar-adapt; \
sar-adapt completions zsh > ~/.zfunc/_sar-adapt; sar-adapt completions fish > ~/.config/fish/completions/sar-adapt.fish"
)]
pub struct Args {
    /// The shell to complete for.
    #[arg(value_enum)]
    shell: clap_complete::Shell,
}

#[derive(clap::Args, Debug)]
#[command(after_help = "Read it with: sar-adapt man | man -l -")]
pub struct ManArgs {
    /// The page of one subcommand (e.g. `run`) instead of the main page.
    #[arg(value_name = "SUBCOMMAND")]
    subcommand: Option<String>,
    /// Write every page (sar-adapt.1 and sar-adapt-SUBCOMMAND.1) into DIR instead.
    #[arg(long, value_name = "DIR", conflicts_with = "subcommand")]
    out_dir: Option<std::path::PathBuf>,
}

/// Writes `bytes` to stdout through [`Out`] (a closed pipe ends quietly).
fn emit(bytes: Vec<u8>) -> Outcome {
    let mut out = Out::new();
    let text = String::from_utf8(bytes)
        .map_err(|_| Failure::Runtime("generated text is not UTF-8".into()))?;
    for l in text.lines() {
        super::out::outln!(out, "{l}");
    }
    out.finish()
}

pub fn completions(a: Args) -> Outcome {
    let mut cmd = Cli::command();
    let mut buf = Vec::new();
    clap_complete::generate(a.shell, &mut cmd, "sar-adapt", &mut buf);
    emit(buf)
}

pub fn man(a: ManArgs) -> Outcome {
    let cmd = Cli::command();
    if let Some(dir) = &a.out_dir {
        return clap_mangen::generate_to(cmd, dir).map_err(|e| {
            Failure::Runtime(format!(
                "cannot write the man pages to {}: {e}",
                dir.display()
            ))
        });
    }
    let page = match &a.subcommand {
        None => cmd,
        Some(name) => {
            let names: Vec<String> = cmd
                .get_subcommands()
                .map(|c| c.get_name().to_string())
                .collect();
            let sub = cmd.find_subcommand(name).cloned().ok_or_else(|| {
                Failure::Input(format!(
                    "no subcommand `{name}`; there are: {}",
                    names.join(", ")
                ))
            })?;
            sub.name(format!("sar-adapt-{name}"))
        }
    };
    let mut buf = Vec::new();
    clap_mangen::Man::new(page)
        .render(&mut buf)
        .map_err(|e| Failure::Runtime(format!("cannot render the man page: {e}")))?;
    let _ = buf.flush();
    emit(buf)
}
