//! Parameter groups: the gradients of chosen sub-modules split off from the rest, so that each
//! group takes its own optimizer step (its own learning rate).

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;

/// Object-safe visiting of a module by the gradient mover.
pub trait ModuleVisit {
    fn visit_mover(&self, mover: &mut Mover);
}

impl<M: Module> ModuleVisit for M {
    fn visit_mover(&self, mover: &mut Mover) {
        self.visit(mover);
    }
}

/// Moves the visited parameters' gradients from one set to another.
pub struct Mover<'a> {
    from: &'a mut GradientsParams,
    to: GradientsParams,
}

impl ModuleVisitor for Mover<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(g) = self.from.remove::<D>(param.id) {
            self.to.register(param.id, g);
        }
    }
}

/// Splits `grads` into (the rest, the gradients of `parts`' parameters).
pub fn split_off(
    parts: &[&dyn ModuleVisit],
    mut grads: GradientsParams,
) -> (GradientsParams, GradientsParams) {
    let mut mover = Mover { from: &mut grads, to: GradientsParams::new() };
    for part in parts {
        part.visit_mover(&mut mover);
    }
    let split = mover.to;
    (grads, split)
}
