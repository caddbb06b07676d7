<?xml version="1.0"?>
<!--
  The backlash stack for a full ROS 2 installation (ros2 launch backlash_tools backlash.launch.xml
  scenario:=/abs/path/paper_fig3.yaml controller:=mpc): the executables and parameters that
  `backlash run` starts (backlash_tools.launch.plan; tests/test_lifecycle_launch.py keeps the two
  equal), with two differences a launch file cannot avoid:
  - `backlash run` starts the managed nodes with autostart false and drives their lifecycle
    (configure all, activate controller, profile, plant); here autostart defaults to true: each node
    configures and activates itself (the plant publishes sample 0 only once its readers are matched
    and the profile is complete, so the order does not matter). autostart:=false leaves them
    unconfigured for a lifecycle manager (ros2 lifecycle set, nav2_lifecycle_manager).
  - control_delay -1 lets the nodes resolve the scenario's delay (the same rule as backlash run);
    on the wall clock with realtime plant and controller are free on every CPU, as in backlash run
    without pin-cpus (set their cpu_affinity to pin them).
  The recorder writes an MCAP bag folder (out, which must not exist or be empty); record:=false
  leaves it out. Plant and controller hand it the per-sample topics in batches (record_batch 0.05 s,
  backlash_tools.launch.RECORD_BATCH): it has no reader of its own on them, and they start once
  their batch writer has matched it (wait_for_recorder 1). Paths: give the scenario as an absolute path.
-->
<launch>
  <arg name="scenario" description="scenario YAML (an absolute path, or the name of a file in scenarios/)"/>
  <arg name="controller" default="mpc" description="mpc or pi"/>
  <arg name="clock" default="sim" description="sim: lockstep on simulated time; wall: real time at 4 kHz"/>
  <arg name="control_delay" default="-1" description="computational delay N in samples; -1: the scenario's (wall clock: at least 1, default 2)"/>
  <arg name="config" default="" description="MPC configuration or PI variant; empty: the MPC's paper-tuned, the PI's gains as they are"/>
  <arg name="solver" default="daqp" description="MPC solver: daqp, osqp, explicit, explicit_c"/>
  <arg name="command_plan" default="0" description="MPC: every command carries the closed-loop plan of the next M samples (0: none); backlash run's wall-clock default is solver explicit_c with command_plan 16"/>
  <arg name="namespace" default="/" description="every node under this namespace; the plant publishes /clock only in the root"/>
  <arg name="out" default="bag" description="the recorder's bag folder (new or empty)"/>
  <arg name="record" default="true" description="start the recorder"/>
  <arg name="realtime" default="true" description="wall clock: SCHED_FIFO 60/55/50 for plant/controller/profile (free on every CPU, as backlash run without --pin-cpus), memory locked, the plant holding a CPU latency request of 0 us (cpu_dma_latency)"/>
  <arg name="autostart" default="true" description="managed nodes configure and activate themselves; false: unconfigured, for a lifecycle manager"/>

  <let name="rt" value="$(eval '\'$(var clock)\' == \'wall\' and \'$(var realtime)\' == \'true\'')"/>
  <!-- without realtime on the wall clock: normal scheduling, memory unlocked (the nodes' own defaults
       are ros2_control's, FIFO 50 and locked, as backlash run's NO_REALTIME); on sim they are ignored -->
  <let name="nort_priority" value="$(eval '0 if \'$(var clock)\' == \'wall\' else 50')"/>
  <let name="nort_lock" value="$(eval '\'false\' if \'$(var clock)\' == \'wall\' else \'true\'')"/>
  <let name="profile_priority" value="$(eval '50 if $(var rt) else $(var nort_priority)')"/>
  <let name="profile_lock" value="$(eval '\'true\' if $(var rt) else \'$(var nort_lock)\'')"/>
  <let name="loop_prefix" value="$(eval '\'nice -n 5\' if \'$(var clock)\' == \'sim\' and \'$(var record)\' == \'true\' else \'\'')"/>
  <let name="rec" value="$(eval '1 if \'$(var record)\' == \'true\' else 0')"/>

  <group>
    <push-ros-namespace namespace="$(var namespace)"/>

    <node pkg="backlash_tools" exec="recorder_node" name="recorder" args="-o $(var out)" if="$(var record)">
      <!-- the per-sample topics come in the nodes' batches (record_batch), /clock too -->
      <param name="use_sim_time" value="false"/>
      <param name="from_batches" value="true"/>
    </node>

    <!-- the controller: MPC or PI, with or without the wall clock's real-time settings -->
    <node pkg="backlash_mpc" exec="mpc_node" name="mpc" launch-prefix="$(var loop_prefix)"
          if="$(eval '\'$(var controller)\' == \'mpc\' and not $(var rt)')">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="control_delay" value="$(var control_delay)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_profile" value="true"/>
      <param name="wait_for_command_subscribers" value="1"/>
      <param name="wait_for_state_subscribers" value="0"/>
      <param name="record_batch" value="$(eval '0.05 if $(var rec) else 0.0')"/>
      <param name="wait_for_recorder" value="$(eval '1 if $(var rec) else 0')"/>
      <param name="config" value="$(eval '\'$(var config)\' or \'paper-tuned\'')"/>
      <param name="solver" value="$(var solver)"/>
      <param name="command_plan" value="$(var command_plan)"/>
      <param name="thread_priority" value="$(var nort_priority)"/>
      <param name="lock_memory" value="$(var nort_lock)"/>
    </node>
    <node pkg="backlash_mpc" exec="mpc_node" name="mpc"
          if="$(eval '\'$(var controller)\' == \'mpc\' and $(var rt)')">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="control_delay" value="$(var control_delay)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_profile" value="true"/>
      <param name="wait_for_command_subscribers" value="1"/>
      <param name="wait_for_state_subscribers" value="0"/>
      <param name="record_batch" value="$(eval '0.05 if $(var rec) else 0.0')"/>
      <param name="wait_for_recorder" value="$(eval '1 if $(var rec) else 0')"/>
      <param name="thread_priority" value="55"/>
      <param name="lock_memory" value="true"/>
      <param name="config" value="$(eval '\'$(var config)\' or \'paper-tuned\'')"/>
      <param name="solver" value="$(var solver)"/>
      <param name="command_plan" value="$(var command_plan)"/>
    </node>
    <node pkg="backlash_pi" exec="pi_node" name="pi" launch-prefix="$(var loop_prefix)"
          if="$(eval '\'$(var controller)\' == \'pi\' and not $(var rt)')">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="control_delay" value="$(var control_delay)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_profile" value="true"/>
      <param name="wait_for_command_subscribers" value="1"/>
      <param name="wait_for_state_subscribers" value="0"/>
      <param name="record_batch" value="$(eval '0.05 if $(var rec) else 0.0')"/>
      <param name="wait_for_recorder" value="$(eval '1 if $(var rec) else 0')"/>
      <param name="config" value="$(var config)"/>
      <param name="thread_priority" value="$(var nort_priority)"/>
      <param name="lock_memory" value="$(var nort_lock)"/>
    </node>
    <node pkg="backlash_pi" exec="pi_node" name="pi"
          if="$(eval '\'$(var controller)\' == \'pi\' and $(var rt)')">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="control_delay" value="$(var control_delay)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_profile" value="true"/>
      <param name="wait_for_command_subscribers" value="1"/>
      <param name="wait_for_state_subscribers" value="0"/>
      <param name="record_batch" value="$(eval '0.05 if $(var rec) else 0.0')"/>
      <param name="wait_for_recorder" value="$(eval '1 if $(var rec) else 0')"/>
      <param name="thread_priority" value="55"/>
      <param name="lock_memory" value="true"/>
      <param name="config" value="$(var config)"/>
    </node>

    <!-- the plant: publishes sample 0 once its readers are matched and the profile is complete -->
    <node pkg="backlash_plant" exec="plant_node" name="plant" launch-prefix="$(var loop_prefix)"
          unless="$(var rt)">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="control_delay" value="$(var control_delay)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_profile" value="true"/>
      <param name="wait_for_subscribers" value="1"/>
      <param name="record_batch" value="$(eval '0.05 if $(var rec) else 0.0')"/>
      <param name="wait_for_recorder" value="$(eval '1 if $(var rec) else 0')"/>
      <param name="start_delay" value="0.25"/>
      <param name="exit_when_done" value="true"/>
      <param name="publish_clock" value="$(eval '\'$(var namespace)\' == \'/\'')"/>
      <param name="thread_priority" value="$(var nort_priority)"/>
      <param name="lock_memory" value="$(var nort_lock)"/>
    </node>
    <node pkg="backlash_plant" exec="plant_node" name="plant" if="$(var rt)">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="control_delay" value="$(var control_delay)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_profile" value="true"/>
      <param name="wait_for_subscribers" value="1"/>
      <param name="record_batch" value="$(eval '0.05 if $(var rec) else 0.0')"/>
      <param name="wait_for_recorder" value="$(eval '1 if $(var rec) else 0')"/>
      <param name="start_delay" value="0.25"/>
      <param name="exit_when_done" value="true"/>
      <param name="thread_priority" value="60"/>
      <param name="lock_memory" value="true"/>
      <param name="cpu_dma_latency" value="0"/>
      <param name="publish_clock" value="$(eval '\'$(var namespace)\' == \'/\'')"/>
    </node>

    <!-- the profile: publishes once its readers are matched (live, not from transient-local history) -->
    <node pkg="backlash_tools" exec="profile_node" name="profile" launch-prefix="$(var loop_prefix)">
      <param name="scenario" value="$(var scenario)"/>
      <param name="clock" value="$(var clock)"/>
      <param name="autostart" value="$(var autostart)"/>
      <param name="wait_for_reference_subscribers" value="$(eval '2 + $(var rec)')"/>
      <param name="wait_for_load_subscribers" value="$(eval '4 + $(var rec)')"/>
      <param name="wait_for_horizon_subscribers" value="4"/>
      <param name="thread_priority" value="$(var profile_priority)"/>
      <param name="lock_memory" value="$(var profile_lock)"/>
    </node>
  </group>
</launch>
