//! The plan check the readers run: what the whole command needs for a volume, tested once a
//! reader knows the volume's size from its header and before it reads (allocates) the voxels.
//! It lives with the readers because they run it; the command that installs it knows the rest
//! of its memory budget (`crate::memory`).

use crate::data::volume::VoxelType;
use crate::Result;

/// A check of what the whole command needs for a volume of `dims` and type, given the bytes a
/// reader holds beside the voxels while decoding them: installed by a command around its call
/// of [`crate::io::load`] ([`with_plan`]), so that every reader runs it once it knows the
/// volume's size from the header and before it reads the voxels.
pub type PlanCheck = std::rc::Rc<dyn Fn([usize; 3], VoxelType, u64) -> Result<()>>;

thread_local! {
    static PLAN: std::cell::RefCell<Option<PlanCheck>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` with `check` as this thread's plan ([`PlanCheck`]): the readers that `f` calls on
/// this thread run it. The plan before is restored afterwards, on unwinding too.
pub fn with_plan<R>(check: PlanCheck, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<PlanCheck>);
    impl Drop for Restore {
        fn drop(&mut self) {
            PLAN.with(|p| *p.borrow_mut() = self.0.take());
        }
    }
    let _restore = Restore(PLAN.with(|p| p.borrow_mut().replace(check)));
    f()
}

/// Runs this thread's plan, if any, for a volume of `dims` and `ty` whose reader holds
/// `loading` bytes beside the voxels.
pub fn check_plan(dims: [usize; 3], ty: VoxelType, loading: u64) -> Result<()> {
    let check = PLAN.with(|p| p.borrow().clone());
    match check {
        Some(check) => check(dims, ty, loading),
        None => Ok(()),
    }
}
