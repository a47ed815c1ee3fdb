<scene version="3.0.0">
    <!-- Marschner-Lobb (64^3) as an absorption-only tfmedium (black transfer-function colour)
         lit by a constant environment: the same file renders with dvr and with volpath,
         -D integrator=volpath; both estimate the transmittance exp(-tau) times the background. -->
    <default name="integrator" value="dvr"/>
    <default name="spp" value="16"/>
    <default name="res" value="128"/>
    <default name="n" value="64"/>
    <default name="scale" value="1"/>
    <integrator type="$integrator" id="integrator"/>
    <sensor type="perspective" id="sensor">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="3.2, 2.4, 3.2" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant" id="environment"><rgb name="radiance" value="1.0, 0.9, 0.8"/></emitter>
    <medium type="tfmedium" id="medium">
        <string name="filename" value="marschner-lobb:$n"/>
        <string name="transfer_function" value="0 0 0 0 0; 0.4 0 0 0 0.5; 0.5 0 0 0 3; 0.6 0 0 0 0.5; 1 0 0 0 0"/>
        <float name="scale" value="$scale"/>
    </medium>
    <shape type="cube" id="volume">
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
