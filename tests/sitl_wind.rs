//! The SITL's vehicle (the bundled SITL's and the firmware backends') flies in its scenario's wind:
//! held still on the ground, pushed downwind by the drag once it lifts off, and the truth rows log
//! the wind it flies in.

use slungload::scenario::Scenario;
use slungload::sitl_server::vehicle::SimVehicle;
use slungload::sitl_server::SitlConfig;
use slungload_sitl::Vec3;

fn vehicle(scenario: &str) -> SimVehicle {
    let config = SitlConfig::load(None).expect("config/sitl.toml");
    let scenario = Scenario::load(scenario).expect("the scenario");
    SimVehicle::new(&config, &scenario)
}

#[test]
fn the_sitl_vehicle_flies_in_its_scenario_s_wind() {
    let mut v = vehicle("config/windy_hover.toml");
    let dt = v.dt_s();
    // On the ground, rotors stopped: the wind blows (the gusts on a 5 m/s mean from the west), and
    // the ground holds vehicle and load against it.
    let start = *v.plant.state();
    let mut east = 0.0;
    let steps = (2.0 / dt).round() as usize;
    for _ in 0..steps {
        v.step_driven(0.0, Vec3::zeros(), dt);
        east += v.wind_ned_mps().y;
    }
    assert!(east / steps as f64 > 2.0, "{}", east / steps as f64);
    let moved = (v.plant.state().vehicle_position_ned_m - start.vehicle_position_ned_m).norm()
        + (v.plant.state().load_position_ned_m - start.load_position_ned_m).norm();
    assert!(moved < 1e-9, "crept {moved} m on the ground");
    let row = v.truth_row("test");
    assert_eq!(row.wind(), Some(v.wind_ned_mps()));

    // Level thrust 20 % over the vehicle's weight: it lifts off (and the cable, the load lying
    // 0.3 m away, tugs it aside), and the drag carries it east, against the same flight in still air.
    let p = *v.plant.params();
    let lift = 1.2 * p.vehicle_mass_kg * p.gravity_mps2;
    let mut calm = vehicle("paper");
    for _ in 0..steps {
        calm.step_driven(0.0, Vec3::zeros(), dt);
    }
    for _ in 0..steps {
        v.step_driven(lift, Vec3::zeros(), dt);
        calm.step_driven(lift, Vec3::zeros(), dt);
    }
    let (windy, still) = (v.plant.state(), calm.plant.state());
    assert!(
        windy.vehicle_position_ned_m.z < -1.0,
        "{}",
        windy.vehicle_position_ned_m
    );
    let downwind = windy.vehicle_velocity_ned_mps.y - still.vehicle_velocity_ned_mps.y;
    assert!(downwind > 0.05, "{downwind} m/s");
    assert_eq!(calm.wind_ned_mps(), Vec3::zeros());
    assert_eq!(calm.truth_row("test").wind(), Some(Vec3::zeros()));
}
