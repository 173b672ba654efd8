use policy::nets::se3t::*;
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};
fn main() {
    tch::set_num_threads(1);
    let vs = nn::VarStore::new(Device::Cpu);
    let xyz = Tensor::randn([16, 64, 3], (Kind::Float, Device::Cpu));
    let t = Instant::now();
    let g = Graph::knn(&xyz, 8, 1);
    println!("graph {:.1} ms, {} edges", t.elapsed().as_secs_f64() * 1e3, g.edges());
    let fin: Fibre = vec![41, 3];
    let hid: Fibre = vec![8, 8];
    let net = Se3Transformer::new(vs.root() / "n", &fin, &hid, 2, &vec![16], 16);
    let conv = Conv::new(vs.root() / "c", &hid, &hid, 16);
    let f: Features = vec![Some(Tensor::randn([1024, 41, 1], (Kind::Float, Device::Cpu))), Some(Tensor::randn([1024, 3, 3], (Kind::Float, Device::Cpu)))];
    let h: Features = vec![Some(Tensor::randn([1024, 8, 1], (Kind::Float, Device::Cpu))), Some(Tensor::randn([1024, 8, 3], (Kind::Float, Device::Cpu)))];
    let time = |name: &str, run: &dyn Fn() -> Tensor| {
        let _ = run();
        let t = Instant::now();
        for _ in 0..5 { run().sum(Kind::Float).backward(); }
        let fb = t.elapsed().as_secs_f64() * 200.0;
        let t = Instant::now();
        tch::no_grad(|| for _ in 0..5 { let _ = run(); });
        println!("{name}: fwd+bwd {fb:.1} ms, fwd {:.1} ms", t.elapsed().as_secs_f64() * 200.0);
    };
    time("transformer", &|| net.forward(&g, &f)[0].as_ref().unwrap().shallow_clone());
    time("conv 8/8", &|| { let o = conv.forward(&g, &h); o[0].as_ref().unwrap().sum(Kind::Float) + o[1].as_ref().unwrap().sum(Kind::Float) });
}
