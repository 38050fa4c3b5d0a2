//! Every stage kind this binary knows.
use pipeline::Registry;

pub fn registry() -> Registry {
    let mut r = Registry::new();
    toy::register(&mut r);
    scene::register(&mut r);
    grasp::register(&mut r);
    r
}
