//! libtorch is linked, runs on the CPU and trains: a small MLP fitted to
//! y = sin(3x) with AdamW for a few hundred steps must lose most of its loss.

use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

#[test]
fn a_small_mlp_trains_on_the_cpu() {
    policy::device::set_threads(1);
    tch::manual_seed(0);
    let vs = nn::VarStore::new(Device::Cpu);
    let root = vs.root();
    let net = nn::seq()
        .add(nn::linear(&root / "l1", 1, 64, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(&root / "l2", 64, 64, Default::default()))
        .add_fn(|x| x.tanh())
        .add(nn::linear(&root / "l3", 64, 1, Default::default()));
    let mut opt = nn::AdamW::default().build(&vs, 1e-2).unwrap();
    let x = Tensor::linspace(-1.0, 1.0, 256, (Kind::Float, Device::Cpu)).unsqueeze(-1);
    let y = (&x * 3.0).sin();
    let loss = |net: &nn::Sequential| (net.forward(&x) - &y).square().mean(None);
    let first = loss(&net).double_value(&[]);
    for _ in 0..300 {
        let l = loss(&net);
        opt.backward_step(&l);
    }
    let last = loss(&net).double_value(&[]);
    assert!(last.is_finite() && last < first * 0.05, "loss went from {first} to {last}");
}
