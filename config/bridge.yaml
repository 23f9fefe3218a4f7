# The regulator bridge (softarm_ros/nodes/regulator_bridge.py, a lifecycle node; docs/hil.md) as ROS 2 parameters.
# SI units; pressures are gauge, in Pa. Every value is validated against softarm_ros/config.py SPECS.
# The line protocol the serial transport speaks is specified in docs/regulator-protocol.md.
/**:
  ros__parameters:
    bridge:
      transport: serial          # serial (line protocol) | modbus_tcp | modbus_rtu
      port: /dev/ttyACM0         # serial port (serial and modbus_rtu); `softarm regulator-emulator` prints one
      baud: 115200               # bit/s, 8N1; an exchange is ~62 bytes: ~5.4 ms of line time at 115200
      reply_timeout: 0.05        # s to wait for one reply
      rate: 100.0                # Hz, one exchange (and one pressure_measured message) per cycle
      p_max: 100000.0            # Pa; commands above are rejected and counted, output clamped to [0, p_max]
      slew: 2.0e+6               # Pa/s per chamber on what is sent (100 kPa in 50 ms)
      watchdog_timeout: 0.2      # s without a valid command, then vent (the next valid command resumes from 0)
      lost_after: 3              # failed exchanges in a row that mean the device is lost (reconnect)
      backoff_min: 0.1           # s, first reconnect delay (doubles up to backoff_max)
      backoff_max: 2.0           # s
      diagnostics_rate: 2.0      # Hz on /diagnostics
      device_link_timeout: 0.5   # s, set on the device at configure (LINK): it vents by itself after this long
                                 # without a request, e.g. when the bridge is killed (0: keep the device's own)
      autostart: unconfigured    # lifecycle state at start: unconfigured | inactive | active (docs/hil.md)
      status_file: ""            # JSON final status (link losses, vents, failed transitions) for bringup; empty = none
      priority: 0                # SCHED_FIFO priority where permitted; 0 = normal scheduling (docs/hil.md)
      modbus:
        host: 127.0.0.1          # Modbus TCP
        port: 502
        unit: 1
        setpoint_register: 0     # holding registers 0..2: set-points, chambers 1..3
        measured_register: 16    # holding registers 16..18: measured pressures
        vent_register: 32        # write 1 to vent; -1 if the device has none (then venting writes zeros)
        scale: 10.0              # Pa per count (0..655350 Pa in a 16-bit register)
