"""Print, as JSON, the RIHS01 type hash ROS 2 itself (rclpy, rcl, the rosidl-generated type
support) gives each message type named on the command line: a node publishes each type and reads
its own endpoint back from the graph, as ``ros2 topic info -v`` does. Discovery is kept inside
the host (ROS_AUTOMATIC_DISCOVERY_RANGE=OFF is set by the caller)."""

import importlib
import json
import sys

import rclpy


def main(types: list[str]) -> None:
    rclpy.init()
    node = rclpy.create_node("type_hash_probe")
    hashes = {}
    for i, name in enumerate(types):
        package, _, kind = name.split("/")
        msg_class = getattr(importlib.import_module(f"{package}.msg"), kind)
        topic = f"/probe_{i}"
        node.create_publisher(msg_class, topic, 1)
        hashes[name] = str(node.get_publishers_info_by_topic(topic)[0].topic_type_hash)
    node.destroy_node()
    rclpy.shutdown()
    print(json.dumps(hashes))


if __name__ == "__main__":
    main(sys.argv[1:])
