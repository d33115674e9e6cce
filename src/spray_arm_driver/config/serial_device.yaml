# The reference arm controller in the loop (spray_arm_driver/serial_device_node.py, console script
# serial_device_hil): the firmware of docs/SERIAL_PROTOCOL.md on a pty, its motors the simulator's arm. Every
# parameter, declared from spray_arm_driver/config.py: SerialDeviceConfig (tests/unit/test_serial_device_node.py
# checks this file against it). Started by the graph when --set arm_backend=serial.
serial_device:
  ros__parameters:
    link: /tmp/spray_arm_serial    # symlink to the pty the device serves (the driver's serial.port); the graph: ${run_dir}/arm_serial
    watchdog: 0.05                 # s without a command -> motors stopped (zero velocity to the arm)
    state_rate: 100                # Hz of the JOINT_STATE stream (54 bytes each: 47 % of 115200 bit/s)
