//! Initial weights follow the backend seed alone, whatever touches the parameters first. In a
//! file of its own: the backend's random stream is process-wide, and unit tests running beside
//! it in parallel would draw from it between the seed and the policy.

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use policy::{Policy, PolicyConfig};

/// Every parameter's values in module order (ids left out: each new policy gets fresh ones).
fn weights(p: &Policy) -> Vec<f32> {
    struct Gather(Vec<f32>);
    impl burn::module::ModuleVisitor for Gather {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            self.0
                .extend(param.val().into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let mut g = Gather(Vec::new());
    p.visit(&mut g);
    g.0
}

#[test]
fn initial_weights_follow_the_seed_whatever_touches_them_first() {
    let config = PolicyConfig::tiny_for_tests();
    let device = Device::flex();
    device.seed(7);
    let a = weights(&Policy::new(&config, &device).unwrap());
    // The same seed, but the parameters first used by a decode (the order of a forward
    // pass), with more draws from the backend in between.
    device.seed(7);
    let b = Policy::new(&config, &device).unwrap();
    let _noise = Tensor::<2>::random([8, 8], burn::tensor::Distribution::Default, &device);
    let frame = vec![7u8; config.frame_bytes()];
    let mut state = b.begin(&[2, 3]).unwrap();
    state.observe(&frame).unwrap();
    let b = weights(&b);
    assert!(a.len() > 1000 && a == b, "initial weights differ");
}
