"""Launch the structctl_ros node suite (for users who have ROS 2 ``launch``).

    ros2 launch structctl_ros structctl.launch.py config_file:=/abs/two_mass.yaml \
        design_file:=/abs/design.json law:=lqr lockstep:=false run_dir:=/tmp/run

Equivalent to ``structctl run CONFIG --design DESIGN`` without the summary. The nodes
configure and activate themselves (``--autostart``) until a lifecycle supervisor is
used; set ``autostart:=false`` to drive them with ``ros2 lifecycle set``. The per-run
params file that ``structctl run`` writes into its run dir works with ``ros2 run
structctl_ros <node> --ros-args --params-file FILE`` as well.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

ARGS = {
    "config_file": ("", "scenario YAML"),
    "design_file": ("", "design artifact JSON"),
    "law": ("", "control law (empty = the design's default)"),
    "lockstep": ("false", "deterministic lockstep"),
    "run_dir": ("", "directory for final stats and the plant trace"),
    "use_estimator": ("true", "start the estimator (false: direct output feedback only)"),
    "autostart": ("true", "nodes configure+activate themselves"),
}


def generate_launch_description() -> LaunchDescription:
    actions = [DeclareLaunchArgument(name, default_value=default, description=desc)
               for name, (default, desc) in ARGS.items()]
    cfg = {name: LaunchConfiguration(name) for name in ARGS}
    common = {"config_file": cfg["config_file"], "design_file": cfg["design_file"],
              "run_dir": cfg["run_dir"], "lockstep": PythonExpression(["'", cfg["lockstep"], "' == 'true'"])}
    autostart = PythonExpression(["'--autostart' if '", cfg["autostart"], "' == 'true' else ''"])
    waiting = PythonExpression(["'estimator,controller' if '", cfg["use_estimator"],
                                "' == 'true' else 'controller'"])
    specs = [
        ("estimator", dict(common), IfCondition(cfg["use_estimator"])),
        ("controller", dict(common, law=cfg["law"]), None),
        ("plant_sim", dict(common, wait_for=waiting), None),
    ]
    for name, params, condition in specs:
        actions.append(Node(
            package="structctl_ros", executable=name, name=name, output="screen",
            arguments=[autostart], parameters=[params], condition=condition, sigterm_timeout="10"))
    return LaunchDescription(actions)
