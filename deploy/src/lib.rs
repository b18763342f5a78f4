//! The launcher's parts, shared by its binary (`src/main.rs`) and the grid runner
//! (`src/bin/cocrit-experiment`): its flags and their resolved config (`cli`), the run dir's
//! owner lock (`ownership`), a pack launch's runs (`pack`), the Python actors' interpreter (`python`) and the supervision of a
//! run's processes (`supervisor`).

pub mod cli;
pub mod ownership;
pub mod pack;
pub mod python;
pub mod supervisor;
