//! Benchmarks: one full control step of the core, and the paper flight in-process.
//!
//! `cargo bench --bench control_step`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use slungload::scenario::Scenario;
use slungload::sim::{self, RunOptions};
use slungload_core::{CompliantController, Measurement, Quat, Vec3};

fn control_step(c: &mut Criterion) {
    let scenario = Scenario::load("paper").unwrap();
    let mut controller = CompliantController::new(scenario.controller).unwrap();
    // A representative mid-flight state: swinging load, tilted vehicle, moving reference.
    let measurement = Measurement {
        vehicle_position_ned_m: Vec3::new(0.1, -0.2, -4.19),
        vehicle_velocity_ned_mps: Vec3::new(0.3, 0.1, 0.0),
        vehicle_attitude: Quat::from_euler_angles(0.05, -0.08, 0.0),
        load_position_ned_m: Vec3::new(0.3, -0.1, -3.0),
        load_velocity_ned_mps: Vec3::new(0.2, 0.3, 0.01),
    };
    let reference = scenario.reference.sample(10.0);
    c.bench_function(
        "control_step (estimator + admittance + transfer + limits)",
        |b| {
            b.iter(|| {
                controller
                    .step(
                        black_box(&measurement),
                        black_box(&reference),
                        black_box(0.01),
                    )
                    .unwrap()
            })
        },
    );
}

fn paper_flight(c: &mut Criterion) {
    let scenario = Scenario::load("paper").unwrap();
    let mut group = c.benchmark_group("sim");
    group.sample_size(20);
    group.bench_function(
        "paper scenario, 30 s at 1 kHz physics / 100 Hz control",
        |b| {
            b.iter(|| {
                sim::run(
                    black_box(&scenario),
                    RunOptions {
                        seed: 1,
                        disturbances: true,
                    },
                )
                .unwrap()
            })
        },
    );
    group.finish();
}

criterion_group!(benches, control_step, paper_flight);
criterion_main!(benches);
