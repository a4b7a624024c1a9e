<?xml version="1.0" encoding="UTF-8"?>
<document version="2.0.0">
  <chunk label="Chunk 1" enabled="true">
    <sensors next_id="3">
      <sensor id="0" label="cam00" type="frame">
        <resolution width="48" height="36"/>
        <property name="pixel_width" value="0.0043"/>
        <property name="fixed" value="false"/>
        <calibration type="frame" class="adjusted">
          <resolution width="48" height="36"/>
          <f>45.88733408972945</f>
          <cx>2.5</cx>
          <cy>-1.5</cy>
          <b1>0.45887334089729137</b1>
          <k1>-0.1</k1>
          <k2>0.01</k2>
          <k3>0.0</k3>
          <p1>-0.0005</p1>
          <p2>0.0008</p2>
        </calibration>
      </sensor>
      <sensor id="1" label="cam01" type="frame">
        <resolution width="48" height="36"/>
        <property name="pixel_width" value="0.0043"/>
        <property name="fixed" value="false"/>
        <calibration type="frame" class="adjusted">
          <resolution width="48" height="36"/>
          <f>45.88733408972945</f>
          <cx>2.5</cx>
          <cy>-1.5</cy>
          <b1>0.45887334089729137</b1>
          <k1>-0.1</k1>
          <k2>0.01</k2>
          <k3>0.0</k3>
          <p1>-0.0005</p1>
          <p2>0.0008</p2>
        </calibration>
      </sensor>
      <sensor id="2" label="cam02" type="frame">
        <resolution width="48" height="36"/>
        <property name="pixel_width" value="0.0043"/>
        <property name="fixed" value="false"/>
        <calibration type="frame" class="adjusted">
          <resolution width="48" height="36"/>
          <f>45.88733408972945</f>
          <cx>2.5</cx>
          <cy>-1.5</cy>
          <b1>0.45887334089729137</b1>
          <k1>-0.1</k1>
          <k2>0.01</k2>
          <k3>0.0</k3>
          <p1>-0.0005</p1>
          <p2>0.0008</p2>
        </calibration>
      </sensor>
    </sensors>
    <components next_id="1" active_id="0">
      <component id="0" label="Component 1"/>
    </components>
    <cameras next_id="4" next_group_id="0">
      <camera id="0" sensor_id="0" component_id="0" label="cam00_light01">
        <transform>0.9224000731053082 -0.38382097924319336 0.043122627796990165 -2.175791515995803 -0.3414731517234594 -0.862572089512512 -0.3733168587755794 4.936800993915461 0.18048321746735607 0.32962227820160267 -0.9267011179046976 -2.182907770441059 0.0 0.0 0.0 1.0</transform>
      </camera>
      <camera id="1" sensor_id="1" component_id="0" label="cam01_light00">
        <transform>-0.8747053911949132 -0.25733487792712967 0.4106936074700734 -2.873665646895763 0.051310192573867756 -0.8918012121634805 -0.44950846724147375 5.081459200639154 0.48193126351439997 -0.3721147115957333 0.793267230295969 -5.4484575070809065 0.0 0.0 0.0 1.0</transform>
      </camera>
      <camera id="2" sensor_id="2" component_id="0" label="cam02_light01">
        <transform>0.36756069504509026 -0.787597921433085 -0.494559045627773 -1.1549436570147082 0.26580418736080436 -0.4206341169958482 0.8674186265008293 2.5811278845157544 -0.8912055147043425 -0.4502848584767277 0.05473825707090804 -4.046278684333555 0.0 0.0 0.0 1.0</transform>
      </camera>
      <camera id="3" sensor_id="0" component_id="0" label="never_aligned"/>
    </cameras>
    <transform>
      <rotation locked="true">0.47523587899288117 -0.45209269603286445 0.7548265055703857 0.25733487792712967 0.8918012121634805 0.3721147115957333 -0.8413855358396011 0.017400924615736252 0.5401551516947928</rotation>
      <translation locked="true">10.0 -3.0 0.5</translation>
      <scale locked="true">1.7</scale>
    </transform>
  </chunk>
</document>
