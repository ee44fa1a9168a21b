//! The RTDE variables of an e-Series controller (the RTDE guide's output and input lists) with
//! their types; the emulator answers setup requests from these tables.

use crate::real::rtde::VarType;
use VarType::*;

const OUTPUTS: &[(&str, VarType)] = &[
    ("timestamp", Double),
    ("target_q", Vector6d),
    ("target_qd", Vector6d),
    ("target_qdd", Vector6d),
    ("target_current", Vector6d),
    ("target_moment", Vector6d),
    ("actual_q", Vector6d),
    ("actual_qd", Vector6d),
    ("actual_current", Vector6d),
    ("actual_current_window", Vector6d),
    ("joint_control_output", Vector6d),
    ("actual_TCP_pose", Vector6d),
    ("actual_TCP_speed", Vector6d),
    ("actual_TCP_force", Vector6d),
    ("target_TCP_pose", Vector6d),
    ("target_TCP_speed", Vector6d),
    ("actual_digital_input_bits", Uint64),
    ("joint_temperatures", Vector6d),
    ("actual_execution_time", Double),
    ("robot_mode", Int32),
    ("joint_mode", Vector6Int32),
    ("safety_mode", Int32),
    ("safety_status", Int32),
    ("actual_tool_accelerometer", Vector3d),
    ("speed_scaling", Double),
    ("target_speed_fraction", Double),
    ("actual_momentum", Double),
    ("actual_main_voltage", Double),
    ("actual_robot_voltage", Double),
    ("actual_robot_current", Double),
    ("actual_joint_voltage", Vector6d),
    ("actual_digital_output_bits", Uint64),
    ("runtime_state", Uint32),
    ("elbow_position", Vector3d),
    ("elbow_velocity", Vector3d),
    ("robot_status_bits", Uint32),
    ("safety_status_bits", Uint32),
    ("analog_io_types", Uint32),
    ("standard_analog_input0", Double),
    ("standard_analog_input1", Double),
    ("standard_analog_output0", Double),
    ("standard_analog_output1", Double),
    ("io_current", Double),
    ("euromap67_input_bits", Uint32),
    ("euromap67_output_bits", Uint32),
    ("euromap67_24V_voltage", Double),
    ("euromap67_24V_current", Double),
    ("tool_mode", Uint32),
    ("tool_analog_input_types", Uint32),
    ("tool_analog_input0", Double),
    ("tool_analog_input1", Double),
    ("tool_output_voltage", Int32),
    ("tool_output_current", Double),
    ("tool_temperature", Double),
    ("tcp_force_scalar", Double),
    ("output_bit_registers0_to_31", Uint32),
    ("output_bit_registers32_to_63", Uint32),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("tool_output_mode", Uint8),
    ("tool_digital_output0_mode", Uint8),
    ("tool_digital_output1_mode", Uint8),
    ("payload", Double),
    ("payload_cog", Vector3d),
    ("payload_inertia", Vector6d),
    ("script_control_line", Uint32),
    ("ft_raw_wrench", Vector6d),
    ("joint_position_deviation_ratio", Double),
    ("collision_detection_ratio", Double),
    ("time_scale_source", Int32),
];

const INPUTS: &[(&str, VarType)] = &[
    ("speed_slider_mask", Uint32),
    ("speed_slider_fraction", Double),
    ("standard_digital_output_mask", Uint8),
    ("standard_digital_output", Uint8),
    ("configurable_digital_output_mask", Uint8),
    ("configurable_digital_output", Uint8),
    ("tool_digital_output_mask", Uint8),
    ("tool_digital_output", Uint8),
    ("standard_analog_output_mask", Uint8),
    ("standard_analog_output_type", Uint8),
    ("standard_analog_output_0", Double),
    ("standard_analog_output_1", Double),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("external_force_torque", Vector6d),
];

/// `<prefix><n>` with n in `range`: the general-purpose registers.
fn register(name: &str, prefix: &str, range: std::ops::Range<u32>) -> bool {
    name.strip_prefix(prefix).and_then(|n| n.parse::<u32>().ok().filter(|_| !n.starts_with('+'))).is_some_and(|n| range.contains(&n))
}

fn registers(name: &str, side: &str) -> Option<VarType> {
    if register(name, &format!("{side}_bit_register_"), 64..128) {
        Some(Bool)
    } else if register(name, &format!("{side}_int_register_"), 0..48) {
        Some(Int32)
    } else if register(name, &format!("{side}_double_register_"), 0..48) {
        Some(Double)
    } else {
        None
    }
}

/// The type of output variable `name`, if the controller has it.
pub fn output_type(name: &str) -> Option<VarType> {
    OUTPUTS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t).or_else(|| registers(name, "output")).or_else(|| registers(name, "input"))
}

/// The type of input variable `name`, if a client may write it.
pub fn input_type(name: &str) -> Option<VarType> {
    INPUTS.iter().find(|(n, _)| *n == name).map(|(_, t)| *t).or_else(|| registers(name, "input"))
}

/// Every output variable name (registers included).
pub fn all_outputs() -> Vec<String> {
    let mut v: Vec<String> = OUTPUTS.iter().map(|(n, _)| n.to_string()).collect();
    for side in ["output", "input"] {
        v.extend((64..128).map(|i| format!("{side}_bit_register_{i}")));
        v.extend((0..48).map(|i| format!("{side}_int_register_{i}")));
        v.extend((0..48).map(|i| format!("{side}_double_register_{i}")));
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variables_and_registers_have_their_types() {
        assert_eq!(output_type("actual_q"), Some(Vector6d));
        assert_eq!(output_type("robot_mode"), Some(Int32));
        assert_eq!(output_type("output_double_register_47"), Some(Double));
        assert_eq!(output_type("input_bit_register_64"), Some(Bool));
        assert_eq!(output_type("output_int_register_48"), None);
        assert_eq!(output_type("output_bit_register_63"), None);
        assert_eq!(input_type("input_double_register_0"), Some(Double));
        assert_eq!(input_type("actual_q"), None);
        assert_eq!(input_type("input_int_register_+1"), None);
        let all = all_outputs();
        assert!(all.iter().all(|n| output_type(n).is_some()));
        assert_eq!(all.len(), OUTPUTS.len() + 2 * (64 + 48 + 48));
    }
}
