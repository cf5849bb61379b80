"""MAVLink on the wire.

- ``transports``: byte transports by URL (udpin, udpout, tcpin, tcpout, serial, loopback, inproc).
- ``channel``: a MAVLink 2 channel over a link (pymavlink's codec, signing, .tlog recording).
- ``frames``: MAVLink 2 frames of pymavlink's message classes packed and read in one pass.
- ``faults``: seeded fault injection on a link (loss, duplication, reordering, corruption, delay).
- ``modes``: flight modes as PX4 and ArduCopter encode them in HEARTBEAT.custom_mode.
- ``flight_log``: a MAVLink log (``mavlink.tlog``) as the recording that expectations read.

May import: base, fmus (its build cache's locks), cosim (and pymavlink); nothing else of the bridge.
"""
