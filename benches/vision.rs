//! Benchmark: detection + pose estimation of one rendered 1600 x 1200 frame (4 robots and the
//! 4 corner markers). Target: < 15 ms median. Run with `cargo bench --features vision --bench vision`.
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use swarmlab::vision::{
    Pipeline, RenderOptions, Renderer, RobotTruth, SyntheticCamera, VisionConfig,
};

fn bench(c: &mut Criterion) {
    // Full-frame detection on every frame (no tracking regions).
    let cfg = VisionConfig {
        annotate_every: 0,
        tracking_roi_px: 0,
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
    // On a shared machine wall time includes waiting for a core; with OpenCV on one thread the
    // thread's on-CPU time (Linux schedstat) is what the frame costs on an idle core.
    if std::env::var("VISION_BENCH_CPU").is_ok() {
        opencv::core::set_num_threads(1).expect("threads");
        // Reference: OpenCV's default detector parameters (3 threshold scales etc.).
        let opencv_defaults = VisionConfig {
            detector: swarmlab::vision::config::DetectorTuning {
                adaptive_thresh_win_min: 3,
                adaptive_thresh_win_max: 23,
                adaptive_thresh_win_step: 10,
                min_perimeter_rate: 0.03,
                max_perimeter_rate: 4.0,
                refine_win_px: 3,
                bits_px_per_cell: 4,
                error_correction_rate: 0.6,
            },
            ..cfg.clone()
        };
        let mut reference =
            Pipeline::calibrate(&opencv_defaults, cam.intrinsics(), &frame).expect("calibrate");
        let mut wall = Vec::new();
        let mut cpu = Vec::new();
        let mut cpu_ref = Vec::new();
        for _ in 0..60 {
            let c0 = thread_cpu_ns();
            black_box(reference.process(&frame).expect("process"));
            cpu_ref.push((thread_cpu_ns() - c0) as f64 / 1e6);
            let (c0, t0) = (thread_cpu_ns(), std::time::Instant::now());
            black_box(pipeline.process(&frame).expect("process"));
            wall.push(t0.elapsed().as_secs_f64() * 1e3);
            cpu.push((thread_cpu_ns() - c0) as f64 / 1e6);
        }
        wall.sort_by(|a, b| a.total_cmp(b));
        cpu.sort_by(|a, b| a.total_cmp(b));
        cpu_ref.sort_by(|a, b| a.total_cmp(b));
        eprintln!(
            "one OpenCV thread: on-CPU median {:.2} ms (min {:.2}), wall median {:.2} ms; \
             with OpenCV default detector parameters: on-CPU median {:.2} ms",
            cpu[30], cpu[0], wall[30], cpu_ref[30]
        );
        opencv::core::set_num_threads(-1).expect("threads");
    }
    let mut g = c.benchmark_group("vision");
    g.sample_size(50);
    g.bench_function("detect_and_pose_1600x1200", |b| {
        b.iter(|| black_box(pipeline.process(black_box(&frame)).expect("process")))
    });
    let tracking = VisionConfig {
        tracking_roi_px: 160,
        full_detect_every: 1_000_000,
        ..cfg.clone()
    };
    let mut p3 = Pipeline::calibrate(&tracking, cam.intrinsics(), &frame).expect("calibrate");
    assert!(p3.process(&frame).expect("process").full_frame);
    g.bench_function("tracked_regions_and_pose_1600x1200", |b| {
        b.iter(|| {
            let out = p3.process(black_box(&frame)).expect("process");
            assert!(!out.full_frame && out.poses.len() == 4);
            black_box(out)
        })
    });
    let mut annotated = cfg.clone();
    annotated.annotate_every = 1;
    let mut p2 = Pipeline::calibrate(&annotated, cam.intrinsics(), &frame).expect("calibrate");
    g.bench_function("detect_pose_and_annotated_jpeg_1600x1200", |b| {
        b.iter(|| black_box(p2.process(black_box(&frame)).expect("process")))
    });
    g.finish();
}

/// On-CPU time of the calling thread, nanoseconds (0 where /proc is unavailable).
fn thread_cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

criterion_group!(benches, bench);
criterion_main!(benches);
