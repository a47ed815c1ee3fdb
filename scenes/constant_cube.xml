<scene version="3.0.0">
    <!-- Analytic case: a constant medium in the cube [-1,1]^3 seen by an orthographic camera
         along -z. Every ray inside the square crosses D = 2:
         L = c (1 - exp(-sigma D)) + I0 exp(-sigma D). -->
    <default name="sigma" value="1.0"/>
    <default name="albedo" value="0.8"/>
    <default name="background" value="0.5"/>
    <default name="res" value="64"/>
    <integrator type="dvr" id="integrator">
        <boolean name="jitter" value="false"/>
        <float name="termination" value="1"/>
    </integrator>
    <sensor type="orthographic" id="sensor">
        <transform name="to_world">
            <scale value="1.5, 1.5, 1"/>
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
    <shape type="cube" id="volume">
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
