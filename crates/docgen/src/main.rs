//! `cargo run -p docgen`: rewrite the generated tables of the README and the results pages
//! from the committed records; `--check`: change nothing, exit 1 naming every stale table and
//! broken link (what CI's `tests/docs.rs` checks); `--links`: the link check alone.

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let mut check = false;
    let mut links_only = false;
    let mut root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--check" => check = true,
            "--links" => links_only = true,
            "--root" => match args.next() {
                Some(r) => root = PathBuf::from(r),
                None => {
                    eprintln!("docgen: --root needs a folder");
                    return ExitCode::from(2);
                }
            },
            "-h" | "--help" => {
                println!(
                    "docgen [--check | --links] [--root DIR]\n\nRewrites the tables between \
                     `<!-- generated:NAME -->` and `<!-- /generated -->` in README.md and \
                     docs/ from the committed records; --check changes nothing and fails on \
                     a stale table or a broken relative link; --links checks the links alone."
                );
                return ExitCode::SUCCESS;
            }
            other => {
                eprintln!("docgen: unknown argument {other:?} (docgen [--check] [--root DIR])");
                return ExitCode::from(2);
            }
        }
    }
    let result = if links_only {
        docgen::broken_links(&root).map(|broken| {
            for b in &broken {
                eprintln!("{b}");
            }
            broken.is_empty()
        })
    } else if check {
        docgen::check(&root).map(|problems| {
            for p in &problems {
                eprintln!("{p}");
            }
            problems.is_empty()
        })
    } else {
        docgen::write(&root).and_then(|written| {
            for s in &written {
                println!("rewrote `{}` in {}", s.name, s.page.display());
            }
            let broken = docgen::broken_links(&root)?;
            for b in &broken {
                eprintln!("{b}");
            }
            Ok(broken.is_empty())
        })
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("docgen: {e}");
            ExitCode::FAILURE
        }
    }
}
