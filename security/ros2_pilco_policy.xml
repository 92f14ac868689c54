<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of the ros2_pilco graph in the namespace /pilco: one enclave per
  node (<namespace>/<node>, the enclave both launchers give each node) and one for a person's
  tools (/pilco/operator, e.g. ROS_SECURITY_ENCLAVE_OVERRIDE=/pilco/operator ros2 topic echo ...).
  Everything not allowed here is denied. Only the learner may publish policy and model, reset the
  plant and switch the controller's mode; only the monitor and the operator may ask the learner to
  relearn (the learner/retrain service and the learner/relearn action). Names follow sros2: a
  relative name is in the profile's namespace, "~/" names are the node's own, "/..." are absolute.
  Another namespace: replace /pilco in every path and ns below. Commands: docs/network.md.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/pilco/plant">
      <profiles>
        <profile ns="/pilco" node="plant">
          <!-- the simulated robot: measured and true state, sample index, simulated time -->
          <topics publish="ALLOW">
            <topic>joint_states</topic>
            <topic>ground_truth</topic>
            <topic>~/sample_index</topic>
            <topic>/clock</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>effort_command</topic>
            <topic>learner/recorded</topic>
            <topic>/clock</topic>
          </topics>
          <!-- ~/reset: only the learner may call it (its enclave below) -->
          <services reply="ALLOW">
            <service>~/reset</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pilco/controller">
      <profiles>
        <profile ns="/pilco" node="controller">
          <topics publish="ALLOW">
            <topic>effort_command</topic>
            <topic>/diagnostics</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <!-- policy: the learner's enclave is the only one allowed to publish it -->
          <topics subscribe="ALLOW">
            <topic>joint_states</topic>
            <topic>policy</topic>
            <topic>/clock</topic>
          </topics>
          <!-- set_parameters (the mode switch): the learner and the operator call it -->
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pilco/monitor">
      <profiles>
        <profile ns="/pilco" node="monitor">
          <topics publish="ALLOW">
            <topic>~/status</topic>
            <topic>/diagnostics</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>joint_states</topic>
            <topic>effort_command</topic>
            <topic>model</topic>
            <topic>learner/status</topic>
            <topic>/clock</topic>
          </topics>
          <!-- asks the learner to relearn (its Relearn action) -->
          <actions call="ALLOW">
            <action>learner/relearn</action>
          </actions>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pilco/learner">
      <profiles>
        <profile ns="/pilco" node="learner">
          <!-- the only enclave that may publish a policy (and a model) -->
          <topics publish="ALLOW">
            <topic>policy</topic>
            <topic>model</topic>
            <topic>~/status</topic>
            <topic>~/recorded</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>joint_states</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
          </topics>
          <!-- ~/retrain: the monitor and the operator call it -->
          <services reply="ALLOW">
            <service>~/retrain</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
          <actions execute="ALLOW">
            <action>~/relearn</action>
          </actions>
          <!-- the only enclave that may reset the plant and switch the controller's mode -->
          <services request="ALLOW">
            <service>plant/reset</service>
            <service>controller/describe_parameters</service>
            <service>controller/get_parameter_types</service>
            <service>controller/get_parameters</service>
            <service>controller/list_parameters</service>
            <service>controller/set_parameters</service>
            <service>controller/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/pilco/operator">
      <profiles>
        <profile ns="/pilco" node="operator">
          <!-- a person's tools (ros2 topic echo, ros2 param, ros2 service call, ros2-pilco echo): watch everything -->
          <topics subscribe="ALLOW">
            <topic>joint_states</topic>
            <topic>ground_truth</topic>
            <topic>effort_command</topic>
            <topic>policy</topic>
            <topic>model</topic>
            <topic>plant/sample_index</topic>
            <topic>monitor/status</topic>
            <topic>learner/status</topic>
            <topic>learner/recorded</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <!-- ask for a relearning session; read and change node parameters (the plant's noise, the controller's mode) -->
          <services request="ALLOW">
            <service>learner/retrain</service>
            <service>plant/describe_parameters</service>
            <service>plant/get_parameter_types</service>
            <service>plant/get_parameters</service>
            <service>plant/list_parameters</service>
            <service>plant/set_parameters</service>
            <service>plant/set_parameters_atomically</service>
            <service>plant/get_type_description</service>
            <service>controller/describe_parameters</service>
            <service>controller/get_parameter_types</service>
            <service>controller/get_parameters</service>
            <service>controller/list_parameters</service>
            <service>controller/set_parameters</service>
            <service>controller/set_parameters_atomically</service>
            <service>controller/get_type_description</service>
            <service>monitor/describe_parameters</service>
            <service>monitor/get_parameter_types</service>
            <service>monitor/get_parameters</service>
            <service>monitor/list_parameters</service>
            <service>monitor/set_parameters</service>
            <service>monitor/set_parameters_atomically</service>
            <service>monitor/get_type_description</service>
            <service>learner/describe_parameters</service>
            <service>learner/get_parameter_types</service>
            <service>learner/get_parameters</service>
            <service>learner/list_parameters</service>
            <service>learner/set_parameters</service>
            <service>learner/set_parameters_atomically</service>
            <service>learner/get_type_description</service>
          </services>
          <actions call="ALLOW">
            <action>learner/relearn</action>
          </actions>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
