//! Benchmark: detection + pose estimation of one rendered 1600 x 1200 frame (4 robots and the
//! 4 corner markers). Target: < 15 ms median. Run with `cargo bench --features vision --bench vision`.
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use swarmlab::vision::{
    Pipeline, RenderOptions, Renderer, RobotTruth, SyntheticCamera, VisionConfig,
};

fn bench(c: &mut Criterion) {
    let cfg = VisionConfig {
        annotate_every: 0,
        ..Default::default()
    };
    let cam = SyntheticCamera::default();
    let mut renderer = Renderer::new(cam.clone(), &cfg.dictionary, 1).expect("renderer");
    let robots: Vec<RobotTruth> = [
        (0.4, 0.5, 0.3),
        (1.5, 0.4, 2.0),
        (1.2, 1.6, -1.0),
        (0.6, 1.3, -2.7),
    ]
    .iter()
    .enumerate()
    .map(|(i, &(x, y, h))| RobotTruth {
        robot_id: i as u32,
        x_m: x,
        y_m: y,
        heading_rad: h,
    })
    .collect();
    let opts = RenderOptions {
        noise_sigma: 2.0,
        blur_sigma: 0.5,
        ..Default::default()
    };
    let frame = renderer.render_arena(&cfg, &robots, &opts).expect("render");
    let mut pipeline = Pipeline::calibrate(&cfg, cam.intrinsics(), &frame).expect("calibrate");
    assert_eq!(pipeline.process(&frame).expect("process").poses.len(), 4);
    if std::env::var("VISION_BENCH_VARIANTS").is_ok() {
        for threads in [-1, 1, 2] {
            opencv::core::set_num_threads(threads).expect("threads");
            let mut ts: Vec<f64> = (0..40)
                .map(|_| {
                    let t = std::time::Instant::now();
                    black_box(pipeline.process(&frame).expect("process"));
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            ts.sort_by(|a, b| a.total_cmp(b));
            eprintln!(
                "threads {threads}: median {:.2} ms, min {:.2} ms",
                ts[20], ts[0]
            );
        }
        opencv::core::set_num_threads(-1).expect("threads");
    }
    let mut g = c.benchmark_group("vision");
    g.sample_size(50);
    g.bench_function("detect_and_pose_1600x1200", |b| {
        b.iter(|| black_box(pipeline.process(black_box(&frame)).expect("process")))
    });
    let mut annotated = cfg.clone();
    annotated.annotate_every = 1;
    let mut p2 = Pipeline::calibrate(&annotated, cam.intrinsics(), &frame).expect("calibrate");
    g.bench_function("detect_pose_and_annotated_jpeg_1600x1200", |b| {
        b.iter(|| black_box(p2.process(black_box(&frame)).expect("process")))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
