use std::time::Instant;
use tch::{Device, Kind, Tensor};
fn main() {
    tch::set_num_threads(1);
    let t = |name: &str, f: &dyn Fn() -> Tensor| {
        let _ = f();
        let s = Instant::now();
        for _ in 0..5 { let _ = f(); }
        println!("{name}: {:.1} ms", s.elapsed().as_secs_f64() * 200.0);
    };
    let v = Tensor::randn([64, 32, 3, 128, 8], (Kind::Float, Device::Cpu));
    let w = Tensor::randn([32, 32], (Kind::Float, Device::Cpu));
    t("matmul 2dx3d", &|| w.matmul(&v.reshape([64, 32, -1])));
    t("matmul flat", &|| w.matmul(&v.transpose(0, 1).reshape([32, -1])));
    t("einsum", &|| Tensor::einsum("oc,bcm->bom", &[&w, &v.reshape([64, 32, -1])], None::<i64>));
    t("norm dim2", &|| v.norm_scalaropt_dim(2.0, [2], true));
    t("mul", &|| &v * &v);
    t("sum dim2", &|| v.sum_dim_intlist(2, true, None::<Kind>));
    t("mish", &|| v.mish());
    t("relu", &|| v.relu());
    t("mean -1", &|| v.mean_dim(-1, false, None::<Kind>));
}
