"""Launch the structctl_ros node suite (for users who have ROS 2 ``launch``).

    ros2 launch structctl_ros structctl.launch.py config_file:=/abs/two_mass.yaml \
        design_file:=/abs/design.json law:=lqr lockstep:=false run_dir:=/tmp/run

Equivalent to ``structctl run CONFIG --design DESIGN`` without the summary: the nodes
start unconfigured and the ``supervisor`` (``--autostart``) configures and activates them
in order, watches them and disarms at ``plant done``. ``use_supervisor:=false``: the nodes
configure and activate themselves (``--autostart``) instead. The per-run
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
    "use_supervisor": ("true", "supervisor manages the nodes (false: they --autostart)"),
}


def generate_launch_description() -> LaunchDescription:
    actions = [DeclareLaunchArgument(name, default_value=default, description=desc)
               for name, (default, desc) in ARGS.items()]
    cfg = {name: LaunchConfiguration(name) for name in ARGS}
    common = {"config_file": cfg["config_file"], "design_file": cfg["design_file"],
              "run_dir": cfg["run_dir"], "lockstep": PythonExpression(["'", cfg["lockstep"], "' == 'true'"])}
    autostart = PythonExpression(["'' if '", cfg["use_supervisor"], "' == 'true' else '--autostart'"])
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
    # last: it finds the others unconfigured and brings them up in order
    for with_estimator, managed in (("true", ["estimator", "controller", "plant_sim"]),
                                    ("false", ["controller", "plant_sim"])):
        when = PythonExpression(["'", cfg["use_supervisor"], "' == 'true' and '", cfg["use_estimator"],
                                 f"' == '{with_estimator}'"])
        actions.append(Node(
            package="structctl_ros", executable="supervisor", name="supervisor", output="screen",
            arguments=["--autostart"], parameters=[dict(common, managed_nodes=managed, auto_arm=True,
                                                        safe_mode_action="zero", stale_after_periods=1000.0)],
            condition=IfCondition(when), sigterm_timeout="10"))
    return LaunchDescription(actions)
