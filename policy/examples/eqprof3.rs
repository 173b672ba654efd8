use policy::nets::vn::*;
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};
fn main() {
    tch::set_num_threads(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let t = |name: &str, f: &dyn Fn() -> Tensor| {
        let _ = f();
        let s = Instant::now();
        for _ in 0..5 { let y = f(); y.sum(Kind::Float).backward(); }
        println!("{name}: fwd+bwd {:.1} ms", s.elapsed().as_secs_f64() * 200.0);
    };
    let edges = Tensor::randn([64, 3, 3, 128, 8], (Kind::Float, Device::Cpu));
    let sc = Tensor::rand([64, 6, 128, 8], (Kind::Float, Device::Cpu));
    let lin_s = VecLinear::new(vs.root() / "a", 3, 32, 6, 0);
    let lin = VecLinear::new(vs.root() / "b", 3, 32, 0, 0);
    let act = VecActivation::new(vs.root() / "c", 32, Act::Relu);
    t("lin3->32 +s", &|| lin_s.vectors(&edges, Some(&sc)));
    t("lin3->32", &|| lin.vectors(&edges, None));
    let h = Tensor::randn([64, 32, 3, 128, 8], (Kind::Float, Device::Cpu)).requires_grad_(true);
    t("act edges", &|| act.forward(&h));
    let p = Tensor::randn([64, 32, 3, 128], (Kind::Float, Device::Cpu)).requires_grad_(true);
    let l2 = VecLinearAct::new(vs.root() / "d", 32, 32, 0, Act::Relu);
    t("linact points", &|| l2.forward(&p, None));
}
