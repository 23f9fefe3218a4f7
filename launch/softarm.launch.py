"""ros2 launch softarm_ros softarm.launch.py scenario:=SCENARIO.yaml [mode:=realtime|fast|lockstep]
[duration:=S] [rate_factor:=F] [record:=FILE.mcap] [gains:=auto|paper|realtime]
[bridge_port:=PORT [bridge_autostart:=active|inactive]]

What ``softarm bringup`` does, for users with ``ros2 launch``: the simulator, controller and trajectory
nodes (and the recorder with ``record:=``), each node's parameters built from the scenario by the same
function bringup uses (``softarm_ros.graph.node_parameters``). When the simulator exits (the run
reached its duration) or any node dies, the whole launch shuts down. Keep DDS on loopback as this
package does: ``export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` before launching.
"""

from launch.actions import DeclareLaunchArgument, EmitEvent, ExecuteProcess, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def _nodes(context, *args, **kwargs):
    from softarm_ros.graph import node_parameters

    def arg(name):
        return LaunchConfiguration(name).perform(context)

    duration = float(arg("duration")) if arg("duration") else None
    sets = [f"bridge.port={arg('bridge_port')}"] if arg("bridge_port") else []
    params = node_parameters(
        arg("scenario"),
        duration=duration,
        mode=arg("mode"),
        rate_factor=float(arg("rate_factor")),
        sets=sets,
        gains=arg("gains"),
    )
    if "regulator_bridge" in params:  # the managed bridge: configured and activated unless bridge_autostart says not
        params["regulator_bridge"]["bridge.autostart"] = arg("bridge_autostart")
    actions = []
    record = arg("record")
    if record:
        from softarm_ros.nodes.recorder import NODE_NAME, command

        params["simulator"]["simulator.wait_for_subscriber"] = NODE_NAME
        actions.append(
            ExecuteProcess(cmd=command(record, scenario=arg("scenario")), output="screen", sigterm_timeout="20")
        )
    nodes = {
        name: Node(package="softarm_ros", executable=name, name=name, output="screen", parameters=[params[name]])
        for name in ("regulator_bridge", "twin", "trajectory", "controller", "simulator")
        if name in params
    }
    actions += list(nodes.values())
    for node in nodes.values():
        actions.append(
            RegisterEventHandler(
                OnProcessExit(target_action=node, on_exit=[EmitEvent(event=Shutdown(reason="a softarm node exited"))])
            )
        )
    return actions


def generate_launch_description():
    """Return the launch description of the softarm graph for one scenario."""
    return LaunchDescription(
        [
            DeclareLaunchArgument("scenario", description="scenario file (closed loop)"),
            DeclareLaunchArgument(
                "mode",
                default_value="realtime",
                choices=["realtime", "fast", "lockstep"],
                description="simulator pacing",
            ),
            DeclareLaunchArgument("duration", default_value="", description="sim seconds (default: the scenario's)"),
            DeclareLaunchArgument("rate_factor", default_value="1.0", description="sim s per wall s (realtime)"),
            DeclareLaunchArgument("record", default_value="", description="MCAP file to record to (empty: none)"),
            DeclareLaunchArgument(
                "bridge_port",
                default_value="",
                description="regulator port: runs the regulator bridge, the plant on its measured "
                "pressures (docs/hil.md; empty: no bridge)",
            ),
            DeclareLaunchArgument(
                "bridge_autostart",
                default_value="active",
                choices=["unconfigured", "inactive", "active"],
                description="lifecycle state the regulator bridge drives itself to",
            ),
            DeclareLaunchArgument(
                "gains",
                default_value="auto",
                choices=["auto", "paper", "realtime"],
                description="controller gain set (docs/graph.md): auto = realtime set in realtime mode",
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
