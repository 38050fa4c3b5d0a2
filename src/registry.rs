//! Every stage kind this binary knows.
use pipeline::Registry;

pub fn registry() -> Registry {
    let mut r = Registry::new();
    toy::register(&mut r);
    walk::register(&mut r);
    scene::register(&mut r);
    place::register(&mut r);
    filter::register(&mut r);
    export::register(&mut r);
    grasp::register(&mut r);
    // The infill passes on what the filter reports from the walk and the grasp.
    let grasp_info = pipeline::Stage::info(&grasp::stage::GraspStage);
    let keep = ["end_distance_m", "facing_deg", "fingertip_contacts", "palm_contact", "hand"];
    r.register(infill::stage::Infill::passing(
        grasp_info.metrics.into_iter().filter(|m| keep.contains(&m.name)).collect(),
    ));
    r
}
