<?xml version="1.0"?>
<!--
  Aerosonde small fixed-wing UAV for the Albatross SITL.

  Data: Beard & McLain, Small Unmanned Aircraft, 2nd ed., appendix E (Aerosonde):
  m = 11 kg, S = 0.55 m^2, b = 2.8956 m, c = 0.18994 m, Jx = 0.824, Jy = 1.135, Jz = 1.759,
  Jxz = 0.120 kg m^2, and the stability and control derivatives below. Surface deflections
  follow the book's sign convention (positive elevator pitches nose down, positive aileron
  rolls right, positive rudder yaws nose left). The control surfaces are driven by the
  shim's inner attitude loop through first-order actuators (properties ap/*-cmd-rad).
  Deviations from the book, on purpose: drag is CD0 + CL^2/(pi e AR) with the spec's
  CD0 = 0.0424, and lift stalls at 12.6 deg (CLmax 1.46) rather than at the book's
  alpha0 = 0.47 rad, whose CLmax of 2.3 no small airfoil reaches.
-->
<fdm_config name="aerosonde" version="2.0" release="BETA">
  <fileheader>
    <author>Albatross</author>
    <description>Aerosonde UAV from Beard and McLain, Small Unmanned Aircraft</description>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.55 </wingarea>
    <wingspan unit="M"> 2.8956 </wingspan>
    <chord unit="M"> 0.18994 </chord>
    <htailarea unit="M2"> 0.1 </htailarea>
    <htailarm unit="M"> 0.8 </htailarm>
    <vtailarea unit="M2"> 0.05 </vtailarea>
    <vtailarm unit="M"> 0.8 </vtailarm>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> -0.5 </x> <y> 0 </y> <z> 0.05 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 0.824 </ixx>
    <iyy unit="KG*M2"> 1.135 </iyy>
    <izz unit="KG*M2"> 1.759 </izz>
    <ixz unit="KG*M2"> 0.120 </ixz>
    <emptywt unit="KG"> 11.0 </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <ground_reactions>
    <contact type="STRUCTURE" name="NOSE">
      <location unit="M"> <x> -0.6 </x> <y> 0 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEFT_WING">
      <location unit="M"> <x> 0.1 </x> <y> -1.4 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="RIGHT_WING">
      <location unit="M"> <x> 0.1 </x> <y> 1.4 </y> <z> -0.1 </z> </location>
      <static_friction> 0.8 </static_friction> <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff> <damping_coeff unit="N/M/SEC"> 200 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion>
    <engine file="aerosonde_motor">
      <feed>0</feed>
      <thruster file="aerosonde_prop">
        <location unit="M"> <x> -0.4 </x> <y> 0 </y> <z> 0 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
        <p_factor> 0 </p_factor>
      </thruster>
    </engine>
    <tank type="FUEL">
      <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
      <capacity unit="LBS"> 0.001 </capacity>
      <contents unit="LBS"> 0.001 </contents>
    </tank>
  </propulsion>

  <flight_control name="surface actuators">
    <property value="0"> ap/aileron-cmd-rad </property>
    <property value="0"> ap/elevator-cmd-rad </property>
    <property value="0"> ap/rudder-cmd-rad </property>
    <channel name="aileron">
      <actuator name="fcs/aileron-actuator">
        <input>ap/aileron-cmd-rad</input>
        <lag>40</lag>
        <rate_limit>5.0</rate_limit>
        <clipto><min>-0.45</min><max>0.45</max></clipto>
        <output>fcs/aileron-pos-rad</output>
      </actuator>
    </channel>
    <channel name="elevator">
      <actuator name="fcs/elevator-actuator">
        <input>ap/elevator-cmd-rad</input>
        <lag>40</lag>
        <rate_limit>5.0</rate_limit>
        <clipto><min>-0.45</min><max>0.45</max></clipto>
        <output>fcs/elevator-pos-rad</output>
      </actuator>
    </channel>
    <channel name="rudder">
      <actuator name="fcs/rudder-actuator">
        <input>ap/rudder-cmd-rad</input>
        <lag>40</lag>
        <rate_limit>5.0</rate_limit>
        <clipto><min>-0.45</min><max>0.45</max></clipto>
        <output>fcs/rudder-pos-rad</output>
      </actuator>
    </channel>
  </flight_control>

  <aerodynamics>
    <axis name="LIFT">
    <function name="aero/coefficient/CLalpha">
      <description>Lift vs alpha: CL0 + CLa*alpha, stall past 12.6 deg</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <table>
          <independentVar>aero/alpha-rad</independentVar>
          <tableData>
            -1.5708   0.000
            -0.5236  -0.700
            -0.3500  -0.750
            -0.2600  -0.820
            -0.2000  -0.892
             0.0000   0.230
             0.2200   1.464
             0.2600   1.350
             0.3500   1.050
             0.5236   0.900
             0.7854   0.950
             1.5708   0.000
          </tableData>
        </table>
      </product>
    </function>
    <function name="aero/coefficient/CLq">
      <description>Lift due to pitch rate</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>aero/ci2vel</property>
        <property>velocities/q-aero-rad_sec</property>
        <value>7.95</value>
      </product>
    </function>
    <function name="aero/coefficient/CLde">
      <description>Lift due to elevator</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>fcs/elevator-pos-rad</property>
        <value>0.13</value>
      </product>
    </function>
    </axis>
    <axis name="DRAG">
    <function name="aero/coefficient/CD0">
      <description>Parasitic drag</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <value>0.0424</value>
      </product>
    </function>
    <function name="aero/coefficient/CDi">
      <description>Induced drag CL^2/(pi e AR), e = 0.9, AR = b^2/S = 15.25</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <value>0.0232</value>
        <pow>
          <sum>
            <value>0.23</value>
            <product><value>5.61</value><property>aero/alpha-rad</property></product>
          </sum>
          <value>2</value>
        </pow>
      </product>
    </function>
    <function name="aero/coefficient/CDde">
      <description>Drag due to elevator</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <abs><property>fcs/elevator-pos-rad</property></abs>
        <value>0.0135</value>
      </product>
    </function>
    <function name="aero/coefficient/CDbeta">
      <description>Drag due to sideslip</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <abs><property>aero/beta-rad</property></abs>
        <value>0.05</value>
      </product>
    </function>
    </axis>
    <axis name="SIDE">
    <function name="aero/coefficient/CYb">
      <description>Side force due to beta</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>aero/beta-rad</property>
        <value>-0.98</value>
      </product>
    </function>
    <function name="aero/coefficient/CYda">
      <description>Side force due to aileron</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>fcs/aileron-pos-rad</property>
        <value>0.075</value>
      </product>
    </function>
    <function name="aero/coefficient/CYdr">
      <description>Side force due to rudder</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>fcs/rudder-pos-rad</property>
        <value>0.19</value>
      </product>
    </function>
    </axis>
    <axis name="ROLL">
    <function name="aero/coefficient/Clb">
      <description>Roll moment due to beta</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>aero/beta-rad</property>
        <value>-0.13</value>
      </product>
    </function>
    <function name="aero/coefficient/Clp">
      <description>Roll damping</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>aero/bi2vel</property>
        <property>velocities/p-aero-rad_sec</property>
        <value>-0.51</value>
      </product>
    </function>
    <function name="aero/coefficient/Clr">
      <description>Roll due to yaw rate</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>aero/bi2vel</property>
        <property>velocities/r-aero-rad_sec</property>
        <value>0.25</value>
      </product>
    </function>
    <function name="aero/coefficient/Clda">
      <description>Roll due to aileron</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>fcs/aileron-pos-rad</property>
        <value>0.17</value>
      </product>
    </function>
    <function name="aero/coefficient/Cldr">
      <description>Roll due to rudder</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>fcs/rudder-pos-rad</property>
        <value>0.0024</value>
      </product>
    </function>
    </axis>
    <axis name="PITCH">
    <function name="aero/coefficient/Cm0">
      <description>Pitch moment at zero alpha</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/cbarw-ft</property>
        <value>0.0135</value>
      </product>
    </function>
    <function name="aero/coefficient/Cmalpha">
      <description>Pitch moment due to alpha</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/cbarw-ft</property>
        <property>aero/alpha-rad</property>
        <value>-2.74</value>
      </product>
    </function>
    <function name="aero/coefficient/Cmq">
      <description>Pitch damping</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/cbarw-ft</property>
        <property>aero/ci2vel</property>
        <property>velocities/q-aero-rad_sec</property>
        <value>-38.21</value>
      </product>
    </function>
    <function name="aero/coefficient/Cmde">
      <description>Pitch moment due to elevator</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/cbarw-ft</property>
        <property>fcs/elevator-pos-rad</property>
        <value>-0.99</value>
      </product>
    </function>
    </axis>
    <axis name="YAW">
    <function name="aero/coefficient/Cnb">
      <description>Yaw moment due to beta</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>aero/beta-rad</property>
        <value>0.073</value>
      </product>
    </function>
    <function name="aero/coefficient/Cnp">
      <description>Yaw due to roll rate</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>aero/bi2vel</property>
        <property>velocities/p-aero-rad_sec</property>
        <value>-0.069</value>
      </product>
    </function>
    <function name="aero/coefficient/Cnr">
      <description>Yaw damping</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>aero/bi2vel</property>
        <property>velocities/r-aero-rad_sec</property>
        <value>-0.095</value>
      </product>
    </function>
    <function name="aero/coefficient/Cnda">
      <description>Adverse yaw</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>fcs/aileron-pos-rad</property>
        <value>-0.011</value>
      </product>
    </function>
    <function name="aero/coefficient/Cndr">
      <description>Yaw due to rudder</description>
      <product>
        <property>aero/qbar-psf</property>
        <property>metrics/Sw-sqft</property>
        <property>metrics/bw-ft</property>
        <property>fcs/rudder-pos-rad</property>
        <value>-0.069</value>
      </product>
    </function>
    </axis>
  </aerodynamics>
</fdm_config>
