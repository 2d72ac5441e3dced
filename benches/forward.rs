//! Forward time of encoder and decoder, batch 1, flex CPU backend: the small network, the compact
//! one, the paper's, and TACK on the pretrained trunk at 320×240 (`objectron`: its decoder pass
//! includes the trunk, as every detection does). `cargo bench --bench forward`.

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use tack::model::{TackConfig, Trunk};

fn forward(c: &mut Criterion) {
    let device = Device::flex();
    let mut group = c.benchmark_group("forward");
    group.sample_size(10);
    for (name, config) in [
        ("small", TackConfig::small()),
        ("compact", TackConfig::compact()),
        ("paper", TackConfig::paper()),
        (
            "objectron",
            TackConfig::new()
                .with_trunk(Trunk::Objectron)
                .with_width(320)
                .with_height(240),
        ),
    ] {
        let model = config.init(&device).expect("valid config");
        let (h, w) = (config.height, config.width);
        let image = Tensor::<4>::random([1, 3, h, w], Distribution::Uniform(0.0, 1.0), &device);
        let target = Tensor::<4>::random([1, 1, h, w], Distribution::Uniform(0.0, 1.0), &device);
        let embedding = model.encode(image.clone(), target.clone());
        group.bench_function(format!("encoder/{name}/{w}x{h}"), |b| {
            b.iter(|| {
                let c = model.encode(image.clone(), target.clone());
                c.into_data()
            })
        });
        group.bench_function(format!("decoder/{name}/{w}x{h}"), |b| {
            b.iter(|| {
                let out = model.decode(embedding.clone(), image.clone());
                out.heatmap.into_data()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, forward);
criterion_main!(benches);
