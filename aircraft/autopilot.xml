<?xml version="1.0"?>
<!--
  uav-cosim autopilot: coordinated turns at a commanded turn rate, altitude hold (or a vertical
  speed to a target altitude), airspeed hold, zero sideslip, for stock JSBSim aircraft. One file for every aircraft: the numbers that differ
  between aircraft (limits, gains, trim feed-forwards) are properties under ap/param/ and
  ap/gain/ that cosim/aircraft.py writes after loading the model (the values below are
  placeholders), so they live next to the code that documents and tests them.

  Units are JSBSim's: feet, seconds, radians; control commands normalised to [-1, 1] (throttle
  [0, 1]). Signs: positive turn rate and bank are to the right (NED yaw, FRD body).

  Engagement: while ap/engage is 0 (initial condition, trim) every integrator is held at zero and
  every output passes the stock fcs/*-cmd-norm value through unchanged, so trim sees the bare
  aircraft; the servos meanwhile follow those stock commands, so they start from the trimmed
  values. Before engaging, the caller copies the trimmed controls and pitch attitude into
  ap/trim/*: the laws command deviations from trim, and engaging causes no jump.

  Servos: each command reaches the stock controls through a servo of our own, a first-order lag
  (20 rad/s; 10 rad/s for the throttle) with a rate limit (2 per second, full travel in half a
  second; throttle 0.5 per second), because the stock T-6 moves its surfaces instantly and gains
  tuned against instant surfaces would be neither realistic nor robust.

  The file is inserted into a stock aircraft before its <flight_control>, so the stock FCS reads
  the commands written here in the same frame. Components that read a property computed further
  down read its value from the previous frame (1/120 s); the "previous" components rely on it.
-->
<system name="uav-cosim autopilot">

  <!-- Commands, set from Python every step -->
  <property value="0"> ap/engage </property>
  <property value="0"> ap/turn-rate-cmd-rad_sec </property>
  <property value="0"> ap/altitude-hold-ft </property>
  <property value="0"> ap/airspeed-hold-fps </property>
  <!-- Climb rate of a commanded climb or descent (with a ramped altitude hold), fed forward so
       the altitude loop tracks the ramp without a steady lag -->
  <property value="0"> ap/climb-rate-ff-fps </property>
  <!-- Vertical-speed mode: while ap/vs-engage is 1 the aircraft climbs or descends toward
       ap/altitude-hold-ft at |ap/vs-cmd-fps| (at most the climb-rate limit), and the altitude
       hold takes over as it nears it: the climb-rate command is the altitude law's,
       altitude-k times the altitude error, limited to |ap/vs-cmd-fps| (no feed-forward).
       With the target far in the command's direction it flies the vertical speed. -->
  <property value="0"> ap/vs-engage </property>
  <property value="0"> ap/vs-cmd-fps </property>

  <!-- Trimmed state, captured from Python just before engaging -->
  <property value="0"> ap/trim/aileron-norm </property>
  <property value="0"> ap/trim/elevator-norm </property>
  <property value="0"> ap/trim/rudder-norm </property>
  <property value="0"> ap/trim/throttle-norm </property>
  <property value="0"> ap/trim/pitch-rad </property>

  <!-- Per-aircraft limits and gains (values are set from cosim/aircraft.py) -->
  <property value="0.5"> ap/param/bank-limit-rad </property>
  <property value="0.3"> ap/param/roll-rate-limit-rad_sec </property>
  <property value="4"> ap/param/bank-cmd-bandwidth-rad_sec </property>
  <property value="10"> ap/param/climb-rate-limit-fps </property>
  <property value="0"> ap/param/elevator-backlash-norm </property>

  <property value="0"> ap/gain/turn-rate-ki </property>
  <property value="0"> ap/gain/bank-kp </property>
  <property value="0"> ap/gain/bank-ki </property>
  <property value="0"> ap/gain/roll-rate-kd </property>

  <property value="0"> ap/gain/altitude-k </property>
  <property value="0"> ap/gain/flight-path-kp </property>
  <property value="0"> ap/gain/flight-path-ki </property>
  <property value="0"> ap/gain/pitch-kp </property>
  <property value="0"> ap/gain/pitch-ki </property>
  <property value="0"> ap/gain/pitch-rate-kd </property>
  <property value="0"> ap/gain/elevator-per-load-factor </property>

  <property value="0"> ap/gain/sideslip-kp </property>
  <property value="0"> ap/gain/sideslip-ki </property>
  <property value="0"> ap/gain/yaw-rate-kd </property>
  <property value="0"> ap/gain/aileron-rudder-crossfeed </property>

  <property value="0"> ap/gain/airspeed-kp </property>
  <property value="0"> ap/gain/airspeed-ki </property>
  <property value="0"> ap/gain/throttle-per-load-factor-sq </property>

  <channel name="Engage">
    <!-- PID trigger semantics: 0 integrates, negative resets the integral to zero and holds it. -->
    <switch name="ap/integrator-trigger">
      <default value="-1"/>
      <test value="0"> ap/engage eq 1 </test>
    </switch>

    <!-- Kinematics of a level coordinated turn at the actual bank angle: body yaw rate
         r = g sin(phi) / V and pitch rate q = g sin(phi) tan(phi) / V. The dampers act on the
         deviation from these, so they do not fight a steady turn. -->
    <fcs_function name="ap/yaw-rate-turn-rad_sec">
      <function>
        <quotient>
          <product>
            <p> accelerations/gravity-ft_sec2 </p>
            <sin><p> attitude/phi-rad </p></sin>
          </product>
          <max><p> velocities/vtrue-fps </p><v> 1 </v></max>
        </quotient>
      </function>
    </fcs_function>

    <fcs_function name="ap/pitch-rate-turn-rad_sec">
      <function>
        <product>
          <p> ap/yaw-rate-turn-rad_sec </p>
          <tan><p> attitude/phi-rad </p></tan>
        </product>
      </function>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </fcs_function>

    <!-- Load factor of a level turn, 1/cos(phi), less the 1 g of straight flight -->
    <fcs_function name="ap/load-factor-excess">
      <function>
        <difference>
          <quotient>
            <v> 1 </v>
            <max><cos><p> attitude/phi-rad </p></cos><v> 0.25 </v></max>
          </quotient>
          <v> 1 </v>
        </difference>
      </function>
    </fcs_function>
  </channel>

  <channel name="Bank command">
    <!-- The measured turn rate trims the bank: at the same bank angle the model's turn rate
         differs with the side force of the rudder and propeller, right against left. The
         measure is the rate of the ground track (the direction of the velocity), which unlike
         the Euler yaw rate does not carry the Dutch roll. Only an integral acts, and only once
         the bank command has settled, so the roll-in is shaped by the rate limit alone. -->
    <fcs_function name="ap/track-rate-rad_sec">
      <function>
        <quotient>
          <sin>
            <difference>
              <p> flight-path/psi-gt-rad </p>
              <p> ap/track-previous-rad </p>
            </difference>
          </sin>
          <max><p> simulation/channel-dt </p><v> 0.001 </v></max>
        </quotient>
      </function>
    </fcs_function>

    <!-- Runs after the rate above, so the rate reads the track of the previous frame -->
    <pure_gain name="ap/track-previous-rad">
      <input> flight-path/psi-gt-rad </input>
      <gain> 1 </gain>
    </pure_gain>

    <summer name="ap/turn-rate-error-rad_sec">
      <input>  ap/turn-rate-cmd-rad_sec </input>
      <input> -ap/track-rate-rad_sec </input>
    </summer>

    <!-- Hold the integral while the bank command slews, while the bank lags it by more than
         2 deg, and while the bank target is at the bank limit (a turn the aircraft cannot fly
         must not wind it up). -->
    <switch name="ap/turn-rate-trigger">
      <default value="0"/>
      <test value="-1"> ap/engage ne 1 </test>
      <test logic="OR" value="1">
        ap/bank-cmd-rate-rad_sec gt  0.02
        ap/bank-cmd-rate-rad_sec lt -0.02
        ap/bank-error-rad gt  0.035
        ap/bank-error-rad lt -0.035
        ap/bank-target-beyond-limit-rad gt 0
      </test>
    </switch>

    <pid name="ap/turn-rate-correction-rad_sec">
      <input> ap/turn-rate-error-rad_sec </input>
      <kp> 0 </kp>
      <ki> ap/gain/turn-rate-ki </ki>
      <kd> 0 </kd>
      <trigger> ap/turn-rate-trigger </trigger>
      <clipto><min> -0.05 </min><max> 0.05 </max></clipto>
    </pid>

    <!-- Level coordinated turn: omega = g tan(phi) / V, so phi = atan(omega V / g) -->
    <fcs_function name="ap/bank-target-unlimited-rad">
      <function>
        <atan>
          <quotient>
            <product>
              <sum>
                <p> ap/turn-rate-cmd-rad_sec </p>
                <p> ap/turn-rate-correction-rad_sec </p>
              </sum>
              <p> velocities/vtrue-fps </p>
            </product>
            <p> accelerations/gravity-ft_sec2 </p>
          </quotient>
        </atan>
      </function>
    </fcs_function>

    <pure_gain name="ap/bank-target-rad">
      <input> ap/bank-target-unlimited-rad </input>
      <gain> 1 </gain>
      <clipto>
        <min> -ap/param/bank-limit-rad </min>
        <max>  ap/param/bank-limit-rad </max>
      </clipto>
    </pure_gain>

    <fcs_function name="ap/bank-target-beyond-limit-rad">
      <function>
        <difference>
          <abs><p> ap/bank-target-unlimited-rad </p></abs>
          <p> ap/param/bank-limit-rad </p>
        </difference>
      </function>
    </fcs_function>

    <!-- First-order approach to the target with the roll rate limited: the rate is explicit,
         so the roll loop can use it as feed-forward. -->
    <fcs_function name="ap/bank-cmd-rate-rad_sec">
      <function>
        <product>
          <p> ap/param/bank-cmd-bandwidth-rad_sec </p>
          <difference>
            <p> ap/bank-target-rad </p>
            <p> ap/bank-cmd-rad </p>
          </difference>
        </product>
      </function>
      <clipto>
        <min> -ap/param/roll-rate-limit-rad_sec </min>
        <max>  ap/param/roll-rate-limit-rad_sec </max>
      </clipto>
    </fcs_function>

    <!-- Pure integrator of the rate; reset to wings level while disengaged -->
    <pid name="ap/bank-cmd-rad">
      <input> ap/bank-cmd-rate-rad_sec </input>
      <kp> 0 </kp>
      <ki type="rect"> 1 </ki>
      <kd> 0 </kd>
      <trigger> ap/integrator-trigger </trigger>
    </pid>
  </channel>

  <channel name="Roll">
    <summer name="ap/bank-error-rad">
      <input>  ap/bank-cmd-rad </input>
      <input> -attitude/phi-rad </input>
    </summer>

    <summer name="ap/roll-rate-error-rad_sec">
      <input>  ap/bank-cmd-rate-rad_sec </input>
      <input> -velocities/p-rad_sec </input>
    </summer>

    <!-- Bank hold with roll-rate damping (the derivative term is the rate error itself) -->
    <pid name="ap/roll-control">
      <input> ap/bank-error-rad </input>
      <kp> ap/gain/bank-kp </kp>
      <ki> ap/gain/bank-ki </ki>
      <kd> ap/gain/roll-rate-kd </kd>
      <pvdot> ap/roll-rate-error-rad_sec </pvdot>
      <trigger> ap/integrator-trigger </trigger>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </pid>

    <summer name="ap/aileron-cmd-norm">
      <input> ap/trim/aileron-norm </input>
      <input> ap/roll-control </input>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </summer>

    <switch name="ap/aileron-servo-input">
      <default value="fcs/aileron-cmd-norm"/>
      <test value="ap/aileron-cmd-norm"> ap/engage eq 1 </test>
    </switch>

    <actuator name="ap/aileron-servo">
      <input> ap/aileron-servo-input </input>
      <lag> 20 </lag>
      <rate_limit> 2 </rate_limit>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </actuator>

    <switch name="ap/aileron-output">
      <default value="fcs/aileron-cmd-norm"/>
      <test value="ap/aileron-servo"> ap/engage eq 1 </test>
      <output> fcs/aileron-cmd-norm </output>
    </switch>
  </channel>

  <channel name="Pitch">
    <summer name="ap/altitude-error-ft">
      <input>  ap/altitude-hold-ft </input>
      <input> -position/h-sl-ft </input>
    </summer>

    <fcs_function name="ap/altitude-climb-cmd-fps">
      <function>
        <sum>
          <product>
            <p> ap/gain/altitude-k </p>
            <p> ap/altitude-error-ft </p>
          </product>
          <p> ap/climb-rate-ff-fps </p>
        </sum>
      </function>
    </fcs_function>

    <!-- The vertical-speed mode's law: the altitude law limited to the commanded speed -->
    <fcs_function name="ap/vs-climb-cmd-fps">
      <function>
        <max>
          <min>
            <product>
              <p> ap/gain/altitude-k </p>
              <p> ap/altitude-error-ft </p>
            </product>
            <abs><p> ap/vs-cmd-fps </p></abs>
          </min>
          <product>
            <v> -1 </v>
            <abs><p> ap/vs-cmd-fps </p></abs>
          </product>
        </max>
      </function>
    </fcs_function>

    <switch name="ap/climb-rate-demand-fps">
      <default value="ap/altitude-climb-cmd-fps"/>
      <test value="ap/vs-climb-cmd-fps"> ap/vs-engage eq 1 </test>
    </switch>

    <pure_gain name="ap/climb-rate-cmd-fps">
      <input> ap/climb-rate-demand-fps </input>
      <gain> 1 </gain>
      <clipto>
        <min> -ap/param/climb-rate-limit-fps </min>
        <max>  ap/param/climb-rate-limit-fps </max>
      </clipto>
    </pure_gain>

    <!-- Climb-rate error as a flight-path angle error, so the gains do not scale with speed -->
    <fcs_function name="ap/flight-path-error-rad">
      <function>
        <quotient>
          <difference>
            <p> ap/climb-rate-cmd-fps </p>
            <p> velocities/h-dot-fps </p>
          </difference>
          <max><p> velocities/vtrue-fps </p><v> 1 </v></max>
        </quotient>
      </function>
    </fcs_function>

    <pid name="ap/pitch-offset-rad">
      <input> ap/flight-path-error-rad </input>
      <kp> ap/gain/flight-path-kp </kp>
      <ki> ap/gain/flight-path-ki </ki>
      <kd> 0 </kd>
      <trigger> ap/integrator-trigger </trigger>
      <clipto><min> -0.25 </min><max> 0.25 </max></clipto>
    </pid>

    <!-- In the vertical-speed mode the commanded flight-path angle is fed forward into the
         pitch, so a climb starts without waiting for the flight-path integral (0 otherwise) -->
    <fcs_function name="ap/vs-flight-path-ff-rad">
      <function>
        <product>
          <p> ap/vs-engage </p>
          <quotient>
            <p> ap/climb-rate-cmd-fps </p>
            <max><p> velocities/vtrue-fps </p><v> 1 </v></max>
          </quotient>
        </product>
      </function>
    </fcs_function>

    <summer name="ap/pitch-cmd-rad">
      <input> ap/trim/pitch-rad </input>
      <input> ap/pitch-offset-rad </input>
      <input> ap/vs-flight-path-ff-rad </input>
    </summer>

    <summer name="ap/pitch-error-rad">
      <input>  ap/pitch-cmd-rad </input>
      <input> -attitude/theta-rad </input>
    </summer>

    <summer name="ap/pitch-rate-error-rad_sec">
      <input>  ap/pitch-rate-turn-rad_sec </input>
      <input> -velocities/q-rad_sec </input>
    </summer>

    <!-- Nose-up demand: pitch hold with pitch-rate damping -->
    <pid name="ap/pitch-control">
      <input> ap/pitch-error-rad </input>
      <kp> ap/gain/pitch-kp </kp>
      <ki> ap/gain/pitch-ki </ki>
      <kd> ap/gain/pitch-rate-kd </kd>
      <pvdot> ap/pitch-rate-error-rad_sec </pvdot>
      <trigger> ap/integrator-trigger </trigger>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </pid>

    <!-- Last frame's command: this component runs before the command is recomputed -->
    <pure_gain name="ap/elevator-cmd-previous-norm">
      <input> ap/elevator-cmd-norm </input>
      <gain> 1 </gain>
    </pure_gain>

    <!-- The extra lift of a bank: nose-up elevator in proportion to the excess load factor,
         so the turn does not wait for the integrators. Positive elevator is nose down. -->
    <fcs_function name="ap/elevator-cmd-norm">
      <function>
        <difference>
          <p> ap/trim/elevator-norm </p>
          <sum>
            <p> ap/pitch-control </p>
            <product>
              <p> ap/gain/elevator-per-load-factor </p>
              <p> ap/load-factor-excess </p>
            </product>
          </sum>
        </difference>
      </function>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </fcs_function>

    <!-- Backlash inverse for an elevator actuator with play (the stock c172x has 0.05 rad):
         lead the command by half the play in the direction it last moved, so the surface
         follows the command instead of resting in the play while the integrators wind up and
         down (a slow altitude limit cycle). The direction keeps its last value (the switch
         reads its own output) while the command is still. -->
    <switch name="ap/elevator-cmd-direction">
      <default value="ap/elevator-cmd-direction"/>
      <test value="1"> ap/elevator-cmd-norm gt ap/elevator-cmd-previous-norm </test>
      <test value="-1"> ap/elevator-cmd-norm lt ap/elevator-cmd-previous-norm </test>
    </switch>

    <fcs_function name="ap/elevator-cmd-compensated-norm">
      <function>
        <sum>
          <p> ap/elevator-cmd-norm </p>
          <product>
            <v> 0.5 </v>
            <p> ap/param/elevator-backlash-norm </p>
            <p> ap/elevator-cmd-direction </p>
          </product>
        </sum>
      </function>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </fcs_function>

    <switch name="ap/elevator-servo-input">
      <default value="fcs/elevator-cmd-norm"/>
      <test value="ap/elevator-cmd-compensated-norm"> ap/engage eq 1 </test>
    </switch>

    <actuator name="ap/elevator-servo">
      <input> ap/elevator-servo-input </input>
      <lag> 20 </lag>
      <rate_limit> 2 </rate_limit>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </actuator>

    <switch name="ap/elevator-output">
      <default value="fcs/elevator-cmd-norm"/>
      <test value="ap/elevator-servo"> ap/engage eq 1 </test>
      <output> fcs/elevator-cmd-norm </output>
    </switch>
  </channel>

  <channel name="Yaw">
    <summer name="ap/yaw-rate-error-rad_sec">
      <input>  ap/yaw-rate-turn-rad_sec </input>
      <input> -velocities/r-rad_sec </input>
    </summer>

    <!-- Nose-right demand: positive sideslip (air from the right) needs the nose to go right;
         the yaw damper acts on the yaw rate beyond the turn's own. -->
    <pid name="ap/yaw-control">
      <input> aero/beta-rad </input>
      <kp> ap/gain/sideslip-kp </kp>
      <ki> ap/gain/sideslip-ki </ki>
      <kd> ap/gain/yaw-rate-kd </kd>
      <pvdot> ap/yaw-rate-error-rad_sec </pvdot>
      <trigger> ap/integrator-trigger </trigger>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </pid>

    <!-- Rudder with the ailerons against their adverse yaw -->
    <fcs_function name="ap/aileron-rudder-crossfeed">
      <function>
        <product>
          <p> ap/gain/aileron-rudder-crossfeed </p>
          <p> ap/roll-control </p>
        </product>
      </function>
    </fcs_function>

    <!-- JSBSim's positive rudder yaws the nose left -->
    <summer name="ap/rudder-cmd-norm">
      <input>  ap/trim/rudder-norm </input>
      <input> -ap/yaw-control </input>
      <input> -ap/aileron-rudder-crossfeed </input>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </summer>

    <switch name="ap/rudder-servo-input">
      <default value="fcs/rudder-cmd-norm"/>
      <test value="ap/rudder-cmd-norm"> ap/engage eq 1 </test>
    </switch>

    <actuator name="ap/rudder-servo">
      <input> ap/rudder-servo-input </input>
      <lag> 20 </lag>
      <rate_limit> 2 </rate_limit>
      <clipto><min> -1 </min><max> 1 </max></clipto>
    </actuator>

    <switch name="ap/rudder-output">
      <default value="fcs/rudder-cmd-norm"/>
      <test value="ap/rudder-servo"> ap/engage eq 1 </test>
      <output> fcs/rudder-cmd-norm </output>
    </switch>
  </channel>

  <channel name="Airspeed">
    <summer name="ap/airspeed-error-fps">
      <input>  ap/airspeed-hold-fps </input>
      <input> -velocities/vtrue-fps </input>
    </summer>

    <!-- Conditional integration: hold the integral while the throttle is saturated in the
         direction the error pushes it, so a long turn at full power does not wind it up. -->
    <switch name="ap/throttle-windup-trigger">
      <default value="0"/>
      <test value="-1"> ap/engage ne 1 </test>
      <test logic="AND" value="1">
        ap/throttle-unlimited-norm ge 1
        ap/airspeed-error-fps gt 0
      </test>
      <test logic="AND" value="1">
        ap/throttle-unlimited-norm le 0
        ap/airspeed-error-fps lt 0
      </test>
    </switch>

    <pid name="ap/throttle-integral">
      <input> ap/airspeed-error-fps </input>
      <kp> 0 </kp>
      <ki> ap/gain/airspeed-ki </ki>
      <kd> 0 </kd>
      <trigger> ap/throttle-windup-trigger </trigger>
    </pid>

    <!-- Induced drag grows with the square of the load factor: feed it forward -->
    <fcs_function name="ap/throttle-unlimited-norm">
      <function>
        <sum>
          <p> ap/trim/throttle-norm </p>
          <product>
            <p> ap/gain/airspeed-kp </p>
            <p> ap/airspeed-error-fps </p>
          </product>
          <p> ap/throttle-integral </p>
          <product>
            <p> ap/gain/throttle-per-load-factor-sq </p>
            <difference>
              <pow>
                <sum><p> ap/load-factor-excess </p><v> 1 </v></sum>
                <v> 2 </v>
              </pow>
              <v> 1 </v>
            </difference>
          </product>
        </sum>
      </function>
    </fcs_function>

    <pure_gain name="ap/throttle-cmd-norm">
      <input> ap/throttle-unlimited-norm </input>
      <gain> 1 </gain>
      <clipto><min> 0 </min><max> 1 </max></clipto>
    </pure_gain>

    <switch name="ap/throttle-servo-input">
      <default value="fcs/throttle-cmd-norm"/>
      <test value="ap/throttle-cmd-norm"> ap/engage eq 1 </test>
    </switch>

    <actuator name="ap/throttle-servo">
      <input> ap/throttle-servo-input </input>
      <lag> 10 </lag>
      <rate_limit> 0.5 </rate_limit>
      <clipto><min> 0 </min><max> 1 </max></clipto>
    </actuator>

    <!-- fcs/throttle-cmd-norm is engine 0's: both models we fly are single-engined -->
    <switch name="ap/throttle-output">
      <default value="fcs/throttle-cmd-norm"/>
      <test value="ap/throttle-servo"> ap/engage eq 1 </test>
      <output> fcs/throttle-cmd-norm </output>
    </switch>
  </channel>

</system>
