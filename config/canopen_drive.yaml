# A real CiA 402 servo drive turning the pump, on SocketCAN can0 at 1 Mbit/s, behind the
# controller in its own process (the worked example of README "A CANopen CiA 402 pump drive"):
#   ros2 run ehs_control ofnbsmc --ros-args --params-file config/canopen_drive.yaml
# or, with the controller over DDS (three processes):
#   ros2 run ehs_control pump_driver --ros-args -p driver:=canopen402 --params-file config/canopen_drive.yaml
# Replace the EDS, the node id and the two scales by your drive's; bring the bus up first
# (sudo ip link set can0 up type can bitrate 1000000). Every key: `ehs config`, config/ehs.yaml.
controller:
  ros__parameters:
    driver: canopen402        # the drive in the controller's process: one loop, no DDS inside
    law: ofnbsmc              # C4, the paper's law: at 1 kHz its exact discretisation (docs/rates.md)
    period: 0.001             # the controller runs at the bus cycle: 1 kHz
    discretisation: auto      # resolves to exact at 1 kHz (`ehs config` says so)
    filter:
      cutoff_hz: 0.0          # no extra low-pass: the drive's encoder is clean
    ros:
      clock_mode: wall
    safety:
      voltage_limit: 300.0    # the pump motor's rating, in its command volts
      angle_limit: 0.6        # [rad] the linkage's mechanical range, with margin
canopen:
  ros__parameters:
    period: 0.001             # = controller.period
    cycle: 0.001              # SYNC every 1 ms: about 25 % load of a 1 Mbit/s bus
    bus:
      interface: socketcan
      channel: can0
      bitrate: 1000000
      simulate: false         # a real drive: no simulated one, the run lasts until stopped
    node_id: 3
    master_id: 127
    eds: /opt/drives/my_servo_drive.eds   # the vendor's EDS (0x6040/41/60/64/3F/FF, 0x1016/17)
    mode: cyclic_sync_velocity
    velocity_per_volt: 100.0  # 0x60FF units per commanded volt (e.g. 0.1 rpm units, 10 rpm/V)
    counts_per_rad: 166886.053  # 2^20 counts per revolution of the actuator: 2^20 / (2 pi)
    angle_offset: 0.0         # [rad] the angle at position actual value 0
    heartbeat:
      producer_time: 0.05     # the drive beats every 50 ms ...
      consumer_time: 0.2      # ... missing 200 ms is a driver fault
      master_time: 0.05       # this driver beats every 50 ms; the drive stops after 175 ms
    pdo_timeout: 0.02         # no TPDO for 20 ms after a SYNC: driver fault (bus-off, cable)
    frozen:
      timeout: 0.25           # the encoder frozen 0.25 s while driving >= frozen.voltage ...
      voltage: 50.0           # ... is a driver fault
    quick_stop:
      deceleration: 3000.0    # [V/s] e-stop: the drive's ramp (0x6085), 300 V down in 0.1 s ...
      timeout: 0.3            # ... then disable voltage (at the latest after this long)
    safety:
      voltage_limit: 300.0
      slew_limit: 1.0e6
      command_timeout: 0.05
      motion:                 # sensor plausibility (docs/canopen.md): your pump's figures
        speed_per_volt: 0.026428  # [rad/s/V] the actuator's no-load speed per volt, Dp kp / A
        hold_speed: 3.7812    # [rad/s] leakage under the largest load, Ct (b2 + tau) / A^2
        leak_ratio: 1.2502    # Ct b1 / A^2
