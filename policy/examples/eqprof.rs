use policy::nets::*;
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};
fn main() {
    tch::set_num_threads(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let cfg = VecEncoderConfig { points: 128, knn: 8, hidden: 32, layers: 4, latent: 32, use_color: true };
    let enc = VecPointNet::new(vs.root() / "e", &cfg);
    let enc16 = VecPointNet::new(vs.root() / "e16", &VecEncoderConfig { hidden: 16, latent: 16, ..cfg.clone() });
    let unet = VecConditionalUnet1d::new(vs.root() / "u", 3, 1, 70, 2, 70, &VecUnetConfig { down_dims: vec![32, 64, 128], kernel: 3 });
    let xyz = Tensor::randn([64, 128, 3], (Kind::Float, Device::Cpu));
    let rgb = Tensor::rand([64, 128, 3], (Kind::Float, Device::Cpu));
    let time = |name: &str, f: &dyn Fn() -> Tensor| {
        let _ = f();
        let t = Instant::now();
        for _ in 0..5 { let y = f(); y.sum(Kind::Float).backward(); }
        println!("{name}: fwd+bwd {:.1} ms", t.elapsed().as_secs_f64() * 200.0);
        let t = Instant::now();
        tch::no_grad(|| for _ in 0..5 { let _ = f(); });
        println!("{name}: fwd {:.1} ms", t.elapsed().as_secs_f64() * 200.0);
    };
    time("knn", &|| { let (_, i) = tch::no_grad(|| Tensor::cdist(&xyz, &xyz, 2.0, 2).topk(8, -1, false, true)); i.to_kind(Kind::Float).requires_grad_(true) });
    time("knn mm", &|| { let (_, i) = tch::no_grad(|| Tensor::cdist(&xyz, &xyz, 2.0, None).topk(8, -1, false, true)); i.to_kind(Kind::Float).requires_grad_(true) });
    time("encoder", &|| enc.forward(&xyz, &rgb));
    time("encoder16", &|| enc16.forward(&xyz, &rgb));
    let x = Tensor::randn([32, 3, 3, 16], (Kind::Float, Device::Cpu));
    let s = Tensor::randn([32, 1, 16], (Kind::Float, Device::Cpu));
    let t = Tensor::zeros([32], (Kind::Int64, Device::Cpu));
    let cv = Tensor::randn([32, 70, 3], (Kind::Float, Device::Cpu));
    let cs = Tensor::randn([32, 2], (Kind::Float, Device::Cpu));
    time("unet", &|| unet.forward(&x, &s, &t, &cv, &cs).0);
}
