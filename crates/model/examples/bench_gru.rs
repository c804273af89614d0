//! One ConvGRU step of MDR's finest stage (hidden 16, input 49: MVS-GA's x_mvs at 512×640), forward alone and
//! forward + backward on the autodiff device, where the trained convolutions run `kernels::flex_autodiff` on flex:
//!
//! ```text
//! cargo run --release -p model --example bench_gru -- <flex|ndarray> [H W]
//! ```
use burn::tensor::{Distribution, Tensor};
use model::mdr::conv_gru::ConvGruConfig;

mod common;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let plain = common::cpu_device(args.get(1).map_or("flex", String::as_str)).expect("flex or ndarray");
    let h: usize = args.get(2).map_or(512, |v| v.parse().expect("H"));
    let w: usize = args.get(3).map_or(640, |v| v.parse().expect("W"));
    let device = plain.clone().autodiff();
    let gru = ConvGruConfig::new(16, 49).init(&device);
    let hidden = Tensor::<4>::random([1, 16, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
    let x = Tensor::<4>::random([1, 49, h, w], Distribution::Normal(0.0, 1.0), &device).require_grad();
    {
        let gru = ConvGruConfig::new(16, 49).init(&plain);
        let hidden = Tensor::<4>::random([1, 16, h, w], Distribution::Normal(0.0, 1.0), &plain);
        let x = Tensor::<4>::random([1, 49, h, w], Distribution::Normal(0.0, 1.0), &plain);
        let (_, s) = common::time_runs(3, || {
            let y = gru.forward(hidden.clone(), x.clone());
            let _ = y.slice([0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
        });
        println!("size={h}x{w} plain s={s:.3}");
    }
    for backward in [false, true] {
        let c0 = common::cpu_seconds();
        let (_, s) = common::time_runs(3, || {
            let y = gru.forward(hidden.clone(), x.clone());
            if backward {
                drop(y.sum().backward());
            } else {
                let _ = y.slice([0..1, 0..1, 0..1, 0..1]).into_scalar::<f32>();
            }
        });
        let cpu = (common::cpu_seconds() - c0) / 4.0;
        println!("size={h}x{w} backward={backward} s={s:.3} cpu_s={cpu:.3} peak_mib={:.0}", common::peak_rss_mib());
    }
}
