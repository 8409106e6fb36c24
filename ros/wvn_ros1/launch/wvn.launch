<launch>
  <!-- roslaunch wvn_ros1 wvn.launch out:=/data/wvn_run  (ROS_PACKAGE_PATH must include wvn-plugins' ros/) -->
  <arg name="config" default="offline"/>
  <arg name="params" default="$(find wvn_ros1)/config/topics.yaml"/>
  <arg name="out"/>
  <arg name="name" default="wvn"/>
  <arg name="use_sim_time" default="false"/>
  <param name="/use_sim_time" value="$(arg use_sim_time)"/>
  <node pkg="wvn_ros1" type="wvn_node" name="$(arg name)" output="screen" required="true"
        args="$(arg config) --params $(arg params) --out $(arg out)">
    <!-- outputs are private topics (~front/traversability, ...): remap them as you like -->
    <remap from="~front/overlay" to="/$(arg name)/overlay"/>
  </node>
</launch>
