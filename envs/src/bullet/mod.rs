//! What PyBullet's (Bullet's) stepping does and rapier does not, rebuilt once for every env that
//! needs it (`../shared/ENVS.md` §1, §4): the Z-up worlds the PyBullet models are built in
//! ([`world`]), btMultiBody's velocity drag ([`drag`]), its joint limits ([`limits`]), the
//! walkers' multibody substep ([`integrator`], made of the unconstrained [`explicit_dynamics`]
//! and the [`constraint_pass`] over [`ground_contact`]'s manifolds) and `getEulerFromQuaternion`
//! ([`euler`]). Nothing here knows an env's observation or reward; the envs are its clients.

pub(crate) mod constraint_pass;
pub(crate) mod drag;
pub(crate) mod euler;
pub(crate) mod explicit_dynamics;
pub(crate) mod ground_contact;
pub(crate) mod integrator;
pub(crate) mod limits;
pub(crate) mod world;
