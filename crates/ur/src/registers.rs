//! The RTDE register table of pih's servo program, defined once: the driver writes and reads
//! these registers, a simulated controller serves them, and `urscript/pih_servo.script`
//! (uploaded as [`PIH_SERVO_SCRIPT`]) is checked against this table by the tests below.

/// pih's own URScript program, uploaded by the driver to the secondary script port: it
/// servoes the tool to the pose streamed over the input registers of this table.
pub const PIH_SERVO_SCRIPT: &str = include_str!("../urscript/pih_servo.script");

/// The RTDE name of the mode input (`input_int_register_0`).
pub const MODE_INPUT: &str = "input_int_register_0";
/// The RTDE names of the target-pose inputs, in pose order.
pub const TARGET_INPUTS: [&str; 6] = [
    "input_double_register_0",
    "input_double_register_1",
    "input_double_register_2",
    "input_double_register_3",
    "input_double_register_4",
    "input_double_register_5",
];
/// The RTDE name of the program's running flag (`output_int_register_0`).
pub const RUNNING_OUTPUT: &str = "output_int_register_0";
/// The RTDE name of a simulated cell's trial number (`output_int_register_1`).
pub const TRIAL_OUTPUT: &str = "output_int_register_1";

/// What the servo program does on its next cycle (the value of [`MODE_INPUT`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub enum ServoMode {
    /// Hold still (`sync()`).
    Hold = 0,
    /// Servo to the target pose (`servoj` to its inverse kinematics).
    Servo = 1,
    /// Decelerate (`stopl`) and exit.
    Stop = 2,
}

impl ServoMode {
    /// The mode a register value asks for; anything unknown holds, as the program does.
    pub fn from_register(value: i32) -> Self {
        match value {
            1 => Self::Servo,
            2 => Self::Stop,
            _ => Self::Hold,
        }
    }

    /// The register value.
    pub fn register(self) -> i32 {
        self as i32
    }
}

/// The outputs the driver reads: time, TCP pose, raw wrench, both status words and the
/// program's two output registers.
pub const DRIVER_OUTPUTS: [&str; 7] = [
    "timestamp",
    "actual_TCP_pose",
    "ft_raw_wrench",
    "robot_status_bits",
    "safety_status_bits",
    RUNNING_OUTPUT,
    TRIAL_OUTPUT,
];

/// The inputs the driver writes, in recipe order: the mode, then the target pose.
pub const DRIVER_INPUTS: [&str; 7] = [
    MODE_INPUT,
    TARGET_INPUTS[0],
    TARGET_INPUTS[1],
    TARGET_INPUTS[2],
    TARGET_INPUTS[3],
    TARGET_INPUTS[4],
    TARGET_INPUTS[5],
];

#[cfg(test)]
mod tests {
    use super::*;

    /// The code lines of the script (comments dropped).
    fn code() -> String {
        PIH_SERVO_SCRIPT
            .lines()
            .map(|l| l.split('#').next().unwrap_or(""))
            .collect::<Vec<_>>()
            .join("\n")
    }

    fn calls(code: &str, function: &str) -> Vec<String> {
        let needle = format!("{function}(");
        code.match_indices(&needle)
            .map(|(i, _)| {
                let rest = &code[i + needle.len()..];
                rest[..rest.find(')').unwrap_or(rest.len())].to_owned()
            })
            .collect()
    }

    /// The register number at the end of an RTDE register name.
    fn index(name: &str) -> String {
        name.rsplit('_').next().unwrap_or("").to_owned()
    }

    #[test]
    fn the_script_reads_and_writes_exactly_the_table() {
        let code = code();
        assert!(MODE_INPUT.starts_with("input_int_register_"));
        let ints = calls(&code, "read_input_integer_register");
        assert_eq!(ints, vec![index(MODE_INPUT)]);
        let floats = calls(&code, "read_input_float_register");
        let expected: Vec<String> = TARGET_INPUTS
            .iter()
            .inspect(|n| assert!(n.starts_with("input_double_register_")))
            .map(|n| index(n))
            .collect();
        assert_eq!(floats, expected, "target pose registers, in pose order");
        assert!(RUNNING_OUTPUT.starts_with("output_int_register_"));
        let writes = calls(&code, "write_output_integer_register");
        assert!(!writes.is_empty());
        for write in writes {
            assert!(
                write.starts_with(&format!("{},", index(RUNNING_OUTPUT))),
                "the program writes only its running flag: {write}"
            );
        }
        let watchdog = calls(&code, "rtde_set_watchdog");
        assert_eq!(watchdog.len(), 1);
        assert!(watchdog[0].starts_with(&format!("\"{MODE_INPUT}\"")));
    }

    #[test]
    fn the_script_handles_every_mode_as_the_table_says() {
        let code = code();
        assert!(code.contains(&format!("mode == {}", ServoMode::Servo.register())));
        assert!(code.contains(&format!("mode == {}", ServoMode::Stop.register())));
        // Hold is the fall-through branch: any other value syncs in place.
        assert!(code.contains("else:\n      sync()"));
        assert_eq!(ServoMode::from_register(7), ServoMode::Hold);
        for m in [ServoMode::Hold, ServoMode::Servo, ServoMode::Stop] {
            assert_eq!(ServoMode::from_register(m.register()), m);
        }
    }
}
