<!-- The mcs instrument seen by an endoscope. The camera sits at the world origin with
     quat "0 1 0 0": it looks along +z with image-up = -y, so MuJoCo's world frame is the
     OpenCV camera frame and poses can be given as T_camera_*. The intrinsics below are
     the defaults (960x540, f = 816 px, centred); synthetic episodes overwrite them. -->
<mujoco model="mcs scene">
  <include file="mcs.xml"/>

  <visual>
    <global offwidth="1920" offheight="1080"/>
    <headlight ambient="0.15 0.15 0.15" diffuse="0.2 0.2 0.2" specular="0.1 0.1 0.1"/>
    <quality shadowsize="0"/>
    <!-- The shaft passes close to the camera on its way to the port: clip near 0.35 mm. -->
    <map znear="0.001" zfar="10"/>
  </visual>

  <worldbody>
    <camera name="endoscope" pos="0 0 0" quat="0 1 0 0" resolution="960 540"
            sensorsize="0.0096 0.0054" focalpixel="816 816" principalpixel="0 0"/>
    <!-- The endoscope's own light: a spot at the camera, falling off with distance. -->
    <light name="endoscope_light" type="spot" pos="0 0 0" dir="0 0 1" cutoff="70" exponent="2"
           attenuation="0.2 4 40" diffuse="1 1 1" specular="0.6 0.6 0.6" castshadow="false"/>
  </worldbody>
</mujoco>
