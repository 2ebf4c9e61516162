"""The hardware bridge: one :class:`~jaxsoft.bridge.arm.Arm` interface, and behind it a
simulated arm in-process, a robot-side agent reached over the network, and ROS 1.

Layout (one concept per module):
    arm.py        the Arm interface and its small state types
    safety.py     limits every command passes in the agent (clamp, rate, non-finite)
    protocol.py   the wire format of PROTOCOL.md (framing, HMAC, payloads)
    keys.py       the shared key (file or environment, never the command line)
    agent.py      the robot-side agent: one Arm served over UDP, with a watchdog
    client.py     AgentClient, the network Arm backend
    sim_arm.py    SimArm, the MuJoCo soft arm as an Arm (real time or lockstep)
    ros_arm.py    RosArm, ROS 1 topics as an Arm (rospy)
    arm_file.py   the TOML description of a real arm (limits, rate, ROS topics)
    pacing.py     a fixed-rate clock for loops that stream commands
    trajectory.py joint trajectories from CSV, sampled at any time
    stream.py     play a trajectory to an Arm
    servo_loop.py close a servo law over any Arm

The agent side (arm, safety, protocol, keys, agent, client, ros_arm, arm_file, pacing)
uses only the standard library, so it runs under a robot computer's system Python (with
rospy and without NumPy); nothing here is imported by ``import jaxsoft``.
"""
