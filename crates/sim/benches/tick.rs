//! One control tick on the 500 Hz hot path: compensation, filter, virtual sensor (Eq 12),
//! wrench limits, vision freshness, state machine, friction (Eq 13 or visual), admittance step,
//! deviation box, compliant pose, workspace box and rate limits.
//!
//! Run with `cargo bench -p sim --bench tick`.

#![allow(missing_docs, clippy::expect_used)]

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use nalgebra::Translation3;

use control::BIAS_SAMPLES;
use control::{
    Admittance, ControlConfig, EstimateSource, InsertionController, LateralSource, Phase, TickInput,
};
use sim::{ContactSim, NoisyEstimates, SimTask, TaskErrors};

/// A controller 0.2 s into its search, with the input of its next tick.
fn searching(vision: bool) -> (InsertionController, TickInput) {
    let config = ControlConfig::default();
    let task = SimTask::classic_pih();
    // 3.2 mm from the hole: a search of a second or more.
    let mut errors = TaskErrors::none();
    errors.peg_from_hole_m = nalgebra::Vector2::new(0.0025, -0.002);
    let hole = SimTask::world_from_presumed_hole();
    let start = hole * Translation3::new(0.0, 0.0, -task.start_height_m);
    let mut sim = ContactSim::new(&task, &config, &hole, &errors, &start, 11);
    let mut camera = NoisyEstimates::new(task.estimates, 11);
    let mut controller = InsertionController::new(&config).expect("config");
    let bias = sim.mean_reading(BIAS_SAMPLES);
    controller.zero_sensor_bias(&bias, &start).expect("bias");
    controller.start(0.0, &start, &hole).expect("start");
    let mut searching_ticks = 0;
    for k in 1..20_000 {
        let t = f64::from(k) * config.timing.period_s;
        camera.observe(t, &sim.true_offset_m());
        let input = TickInput {
            stamp_s: t,
            wrench_sensor: sim.measure(),
            world_from_tip: *sim.world_from_tip(),
            estimate: if vision { camera.latest(t) } else { None },
        };
        if controller.phase() == Phase::Search {
            searching_ticks += 1;
            if searching_ticks == 100 {
                return (controller, input);
            }
        }
        let out = controller.tick(&input);
        sim.command(&out.command);
    }
    panic!("the benchmark episode never searched");
}

fn bench_tick(c: &mut Criterion) {
    for (name, vision) in [
        ("tick/search_virtual_friction", false),
        ("tick/search_visual_friction", true),
    ] {
        let (controller, input) = searching(vision);
        let out = controller.clone().tick(&input);
        let expected = if vision {
            matches!(out.lateral_source, LateralSource::VisualFriction { .. })
        } else {
            out.lateral_source == LateralSource::VirtualFriction
        };
        assert!(expected, "{name}: lateral source {:?}", out.lateral_source);
        c.bench_function(name, |b| {
            b.iter_batched_ref(
                || controller.clone(),
                |c| c.tick(std::hint::black_box(&input)),
                BatchSize::SmallInput,
            )
        });
    }
    let mut admittance =
        Admittance::new(ControlConfig::default().admittance, 0.002).expect("params");
    let q = [0.5, -0.5, -4.0, 0.01, -0.01, 0.001];
    c.bench_function("admittance/step", |b| {
        b.iter(|| admittance.step(std::hint::black_box(&q)))
    });
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
