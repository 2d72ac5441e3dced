//! Training throughput (tasks/s) of one optimiser step — loss, backward, Adam — on the flex CPU
//! backend, for the shipped network (the config in `weights/tack.tack`, at batch 16, the
//! batch of its model card), `tack train`'s default and the paper's. Data generation is left out (it is
//! `tack data bench`, well under 1 % of a step). `cargo bench --bench train [-- NAME]`.

use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::Device;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tack::data::source::DataSource;
use tack::model::{TackConfig, weights};
use tack::train::LossWeights;
use tack::train::loss::{Batch, losses};

fn train_step(c: &mut Criterion) {
    let device = Device::flex().autodiff();
    let sampled = DataSource::default().sampler().expect("procedural shoes");
    let mut group = c.benchmark_group("train_step");
    group.sample_size(10);
    let shipped = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/weights/tack.tack"))
        .expect("weights/tack.tack");
    let (shipped, _) = weights::read_header(&shipped).expect("the shipped weights' header");
    for (name, config, batch) in [
        ("shipped", shipped, 16),
        ("small", TackConfig::small(), 8),
        ("paper", TackConfig::paper(), 4),
    ] {
        let tasks = sampled.sampler.sample_many(0..batch).expect("tasks");
        let input = (config.width, config.height);
        let b = Batch::from_tasks(&tasks, 3, input, sampled.sampler.config().sigma, &device);
        let mut model = Some(config.init(&device).expect("valid config"));
        let mut optim = AdamConfig::new().init();
        group.throughput(Throughput::Elements(batch));
        group.bench_function(
            format!(
                "{name}/{}x{}/base{}/batch{batch}",
                config.width, config.height, config.base_channels
            ),
            |bench| {
                bench.iter(|| {
                    let m = model.take().expect("model");
                    let l = losses(&m, &b, &LossWeights::default());
                    let grads = GradientsParams::from_grads(l.total.backward(), &m);
                    model = Some(optim.step(1e-4, m, grads));
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, train_step);
criterion_main!(benches);
