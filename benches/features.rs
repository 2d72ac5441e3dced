//! XFeat's sparse detection (network, heatmap, non-maximum suppression, top 2 048, descriptors)
//! on one photo-sized image, flex CPU backend: the cost per photo of matching a photo set for
//! `sfm`. The image is seeded rectangles on grey, so that keypoints are found.
//! `cargo bench --bench features`.

use criterion::{Criterion, criterion_group, criterion_main};
use tack::detect::PlanarRgb;
use tack::sfm::xfeat::{WEIGHTS, XFeat};

/// `w × h` grey with 200 seeded rectangles of random grey levels.
fn picture(w: usize, h: usize) -> PlanarRgb {
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut next = |n: usize| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n as u64) as usize
    };
    let mut grey = vec![0.45f32; w * h];
    for _ in 0..200 {
        let (x, y, rw, rh, v) = (next(w), next(h), 8 + next(64), 8 + next(64), next(256));
        for yy in y..(y + rh).min(h) {
            for xx in x..(x + rw).min(w) {
                grey[yy * w + xx] = v as f32 / 255.0;
            }
        }
    }
    PlanarRgb::from_planar(w, h, grey.repeat(3)).expect("a valid image")
}

fn features(c: &mut Criterion) {
    let device = burn::tensor::Device::flex();
    let net = XFeat::from_safetensors(WEIGHTS, &device).expect("the shipped weights");
    let mut group = c.benchmark_group("xfeat");
    group.sample_size(10);
    for (w, h) in [(640, 480), (1024, 768)] {
        let image = picture(w, h);
        group.bench_function(format!("detect/{w}x{h}"), |b| {
            b.iter(|| net.detect(&image, 2048, 0.05).len())
        });
    }
    group.finish();
}

criterion_group!(benches, features);
criterion_main!(benches);
