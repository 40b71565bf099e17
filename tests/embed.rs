#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The embedding example (`examples/embed.rs`), run as the tests run it: a tiny model trained
//! here, loaded by the example's code, which inserts through its own `Robot` with the
//! estimator watching its own camera.

mod common;

#[allow(dead_code)]
#[path = "../examples/embed.rs"]
mod embed;

use common::Tiny;

#[test]
fn the_embedding_example_loads_a_run_and_inserts_through_its_own_robot() {
    let dir = tempfile::tempdir().unwrap();
    let summary = Tiny {
        name: "embed",
        seed: 1,
        task: "medical_pipe",
        camera: None,
        scenes: 60,
        synth_seed: 3,
        variant: "late",
        epochs: 1,
        batch_size: 16,
        lr: 3e-3,
        patches: 1,
    }
    .train(dir.path());
    let o = embed::insert_once(&summary.dir, 4).unwrap();
    eprintln!(
        "{:?} after {:.2} s, {} estimates, {} refused, inserted {}, started {:.2} mm off",
        o.run.phase, o.run.time_s, o.estimates, o.refused, o.inserted, o.start_offset_mm
    );
    // The controller ran to an end, with the camera's estimates through the whole approach
    // (30 a second of robot time), none refused; the truth is the simulator's.
    assert!(
        matches!(
            o.run.phase,
            pih::control::Phase::Done | pih::control::Phase::Failed
        ),
        "{o:?}"
    );
    assert!(o.run.time_s > 0.5, "{o:?}");
    let expected = (o.run.time_s * 30.0) as usize;
    assert!(
        o.estimates + 2 >= expected && o.estimates <= expected + 2,
        "{o:?}"
    );
    assert_eq!(o.refused, 0, "{o:?}");
    assert!(
        o.start_offset_mm > 0.0 && o.start_offset_mm.is_finite(),
        "{o:?}"
    );
    if o.inserted {
        assert_eq!(o.run.phase, pih::control::Phase::Done);
    }
    // A run directory that is not one is named.
    let err = embed::insert_once(&dir.path().join("nothing"), 4)
        .unwrap_err()
        .to_string();
    assert!(err.contains("nothing"), "{err}");
}
