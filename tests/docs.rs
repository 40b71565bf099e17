//! The docs tell the truth: every generated table of the README and the results pages equals
//! what its committed record gives (each record from a clean tree, naming its commit and CPU),
//! and every relative link in README.md, ARCHITECTURE.md, docs/ and the crates' READMEs
//! resolves, anchors included. `cargo run -p docgen` regenerates the tables.

#[test]
fn every_quoted_table_matches_its_record_and_every_link_resolves() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let problems = docgen::check(root).unwrap_or_else(|e| panic!("{e}"));
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    // The README stays a README (issue 37): at most 200 lines, with its headline generated.
    let readme = std::fs::read_to_string(root.join("README.md")).unwrap_or_default();
    assert!(
        readme.lines().count() <= 200,
        "README.md is {} lines",
        readme.lines().count()
    );
    assert!(
        readme.contains("<!-- generated:headline -->"),
        "the headline table is generated"
    );
}
