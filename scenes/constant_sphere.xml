<scene version="3.0.0">
    <!-- Analytic case: a constant medium in the unit sphere seen by a perspective camera at
         distance 4. A ray at distance d from the centre crosses a chord 2 sqrt(1 - d^2). -->
    <default name="sigma" value="1.0"/>
    <default name="albedo" value="0.8"/>
    <default name="background" value="0.5"/>
    <default name="res" value="64"/>
    <integrator type="dvr" id="integrator">
        <boolean name="jitter" value="false"/>
        <float name="termination" value="1"/>
    </integrator>
    <sensor type="perspective" id="sensor">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant" id="environment"><float name="radiance" value="$background"/></emitter>
    <medium type="homogeneous" id="medium">
        <float name="sigma_t" value="$sigma"/>
        <float name="albedo" value="$albedo"/>
    </medium>
    <shape type="sphere" id="volume">
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
