"""A scripted ArduPilot-side peer of the JSON physics interface, as ``libraries/SITL/SIM_JSON.cpp``
behaves: one 16-channel servo packet (magic 18458) per step to the physics at UDP PORT, then wait
for a JSON line, parsed as ArduPilot parses it (each key found with strstr, its value read 2
characters after the key's end, vectors with sscanf "[%f, %f, %f]"); a packet unanswered for 1 s
is resent with the same frame count.

Usage: ``python ardupilot_json_peer.py PORT STEPS PWM [PWM2 PWM3 PWM4]``. Prints one JSON object:
the parsed states (every 100th), the timestamps' steps, the resends, and how many lines failed
ArduPilot's parse.
"""

import json
import re
import socket
import struct
import sys

KEYS = {"timestamp": "", "gyro": "imu", "accel_body": "imu", "position": "", "velocity": "", "quaternion": ""}


def parse_like_ardupilot(line: str) -> dict:
    """SIM_JSON.cpp's parse_sensors: strstr for the section then the key, value at key end + 2."""
    out = {}
    for key, section in KEYS.items():
        start = 0
        if section:
            start = line.find(section)
            if start < 0:
                raise ValueError(f"no section {section}")
            start += len(section) + 1
        at = line.find(key, start)
        if at < 0:
            raise ValueError(f"no key {key}")
        value = line[at + len(key) + 2:]
        if key == "timestamp":
            out[key] = float(re.match(r"[-+0-9.eE]+", value).group())
        else:
            n = 4 if key == "quaternion" else 3
            m = re.match(r"\[" + r",\s*".join([r"([-+0-9.eE]+)"] * n) + r"\]", value)
            if m is None:
                raise ValueError(f"{key}: sscanf would fail on {value[:40]!r}")
            out[key] = [float(v) for v in m.groups()]
    return out


def main(port: int, steps: int, pwm: list[int]) -> int:
    pwm = (pwm * 4)[:4] if len(pwm) == 1 else pwm
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(1.0)
    states, stamps, resends, bad = [], [], 0, 0
    for count in range(steps):
        packet = struct.pack("<HHI16H", 18458, 1000, count, *pwm, *([1000] * 12))
        while True:
            sock.sendto(packet, ("127.0.0.1", port))
            try:
                line = sock.recv(65536).decode()
                break
            except socket.timeout:
                resends += 1
                if resends > 30:
                    print(json.dumps({"error": "no answer", "steps_done": count}))
                    return 1
        try:
            state = parse_like_ardupilot(line.strip())
        except ValueError:
            bad += 1
            continue
        stamps.append(state["timestamp"])
        if count % 100 == 0:
            states.append(state)
    steps_s = sorted({round(b - a, 9) for a, b in zip(stamps, stamps[1:])})
    print(json.dumps({"states": states, "timestamp_steps": steps_s, "resends": resends, "bad_lines": bad, "last": stamps[-1]}))
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]), int(sys.argv[2]), [int(v) for v in sys.argv[3:]]))
